"""What the dashboard previews before a session, computed by the numerical core (no HTTP here).

* :func:`force_law` — the prescribed force ``f_d`` a law gives over the patient's intended movement
  (the minimum-jerk path of their virtual patient), exactly as :meth:`controller.forces.Prescription.evaluate`
  computes it; shown along the movement (assistive negative, resistive positive).
* :func:`demonstrations_dmp` — the DMP that ``paper-dmp`` fits to the patient's demonstrations
  (dmp-trajectory-learning Eqs. (15)–(16), its default gains), rolled out over the mean duration.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from server.errors import ValidationFailed, rebase_field

PREVIEW_POINTS = 201
# paper-dmp's defaults (controller.learners.PaperDMP): N = 10 basis functions, alpha, beta, c.
DMP_DEFAULTS: dict[str, Any] = {"n_basis": 10, "alpha": 5.66, "beta": 6.55, "c": 4.94}


def _unit(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    chord = np.asarray(goal, float) - np.asarray(start, float)
    n = float(np.linalg.norm(chord))
    return chord / n if n > 0 else np.eye(chord.shape[0])[0]


def force_law(
    virtual_patient: dict[str, Any], dims: int, mode: str, profile: dict[str, Any]
) -> dict[str, Any]:
    """``{t_s, f_d_n, distance_m, peak_n, duration_s}`` of the law over the intended movement."""
    from controller.errors import InputError
    from controller.forces import parse_prescription
    from controller.patient import parse_patient

    try:
        rx = parse_prescription({"mode": mode, "profile": profile})
    except InputError as exc:
        raise ValidationFailed(rebase_field(exc.field, "prescription", ""), exc.message) from exc
    pm = parse_patient(virtual_patient, dims)
    t = np.linspace(0.0, pm.duration_s, PREVIEW_POINTS)
    x = pm.intended(t)
    v = np.gradient(x, t, axis=0)
    f = rx.evaluate(t, x, v, pm.start, pm.goal)
    u = _unit(pm.start, pm.goal)
    return {
        "t_s": np.round(t, 4).tolist(),
        "f_d_n": np.round(f @ u, 4).tolist(),
        "distance_m": np.round((x - pm.start) @ u, 5).tolist(),
        "peak_n": round(float(rx.peak_n), 3),
        "duration_s": float(pm.duration_s),
        "mode": rx.mode,
    }


def demonstrations_dmp(demos: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, Any] | None:
    """``{t_s, x_m, n_basis}`` of the DMP fitted to ``[(t_s, x_m), ...]``, or None without demonstrations."""
    from controller import dmp

    if not demos:
        return None
    ts = [np.asarray(t, float) for t, _ in demos]
    xs = [np.asarray(x, float).reshape(len(t), -1) for t, x in demos]
    model = dmp.fit(ts, xs, **DMP_DEFAULTS)
    grid = np.linspace(0.0, model.tau, PREVIEW_POINTS)
    x = dmp.rollout(model, grid)
    return {
        "t_s": np.round(grid, 4).tolist(),
        "x_m": np.round(x, 5).tolist(),
        "n_basis": DMP_DEFAULTS["n_basis"],
    }
