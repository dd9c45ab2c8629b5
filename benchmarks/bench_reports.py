"""How long the session report takes to render for a full-size session.

Builds a synthetic 30-iteration 2-D session at 1 kHz (10 s per iteration: 10 001 samples × 5 traces × 30
iterations) and prints the seconds :func:`server.reports.render_session_report` takes (target: < 3 s).

Run: ``python -m benchmarks.bench_reports``.

:func:`synthetic_session` is also the tests' builder of session dicts: a two-step learning session in the
shape of ilc-prescribed-force (step 1 learns the movement duration with ``f_d = 0``, step 2 the gain with
the prescribed force), computed from a minimum-jerk patient and a spring arm — no learner involved.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from controller.metrics import iteration_metrics, performance_index_ilc

__all__ = ["synthetic_session", "main"]


def _minimum_jerk(t_s: np.ndarray, x0: np.ndarray, xf: np.ndarray, duration_s: float) -> np.ndarray:
    """x = x0 + (xf − x0)(10τ³ − 15τ⁴ + 6τ⁵), τ = t/η clipped to [0, 1] (ilc-prescribed-force Eq. (39))."""
    tau = np.clip(t_s / duration_s, 0.0, 1.0)[:, None]
    return x0 + (xf - x0) * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)


def synthetic_session(
    n_iterations: int = 30,
    dims: int = 2,
    rate_hz: float = 1000.0,
    iteration_s: float = 10.0,
    *,
    mode: str = "assistive",
    seed: int = 0,
    session_id: int = 1,
    patient_code: str = "P-0042",
    created_at: str = "2025-03-04T14:05:00",
    arrays: bool = True,
) -> dict[str, Any]:
    """A session dict (the shape :mod:`server.reports.render` documents) from synthetic data.

    The patient intends a minimum-jerk reach of ``η_h = 2 s`` and has arm stiffness ``k_h = 100 N/m``
    (``f_h = −k_h (x − x_h)``, ilc-prescribed-force Eq. (8)). The first third of the iterations learns the
    duration (``f_d = 0``; ``η_j → η_h``), the rest the gain ``μ_j → μ_h = −1/k_h`` with a sine profile of
    5 N (``x_r = μ_j f_d + x̂_h``, Eq. (36)). The handle follows ``x_r`` with a small lag; the sensor adds
    0.5 N of Gaussian noise, the patient an 8 Hz tremor.

    Parameters
    ----------
    n_iterations : int
    dims : int
        1 or 2.
    rate_hz : float [Hz]
    iteration_s : float [s]
        Length of each iteration's recording.
    mode : str
        ``"assistive"`` or ``"resistive"`` — the sign of ``f_d`` along the motion.
    seed : int
    session_id, patient_code, created_at :
        Identity fields copied into the dict.
    arrays : bool
        Traces as numpy arrays (True) or nested lists (False).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, iteration_s + 0.5 / rate_hz, 1.0 / rate_hz)
    x0 = np.array([-0.10, -0.05])[:dims]
    xf = np.array([0.10, 0.05])[:dims]
    direction = (xf - x0) / np.linalg.norm(xf - x0)
    eta_h, k_h = 2.0, 100.0
    mu_h = -1.0 / k_h  # μ_h = −k_h⁻¹ (ilc-prescribed-force Eqs. (17), (34))
    omega = 1.57
    sign = -1.0 if mode == "assistive" else 1.0
    magnitude = np.where(t <= eta_h, 5.0 * np.sin(omega * t), 0.0)
    n_eta = max(1, n_iterations // 3)
    x_h = _minimum_jerk(t, x0, xf, eta_h)
    iterations = []
    eta_j, mu_j = 0.8, np.zeros(dims)
    for j in range(n_iterations):
        phase = "eta" if j < n_eta else "mu"
        if phase == "eta":
            eta_j = eta_h + (0.8 - eta_h) * 0.55 ** (j + 1) + rng.normal(0.0, 0.003)
            f_d = np.zeros((t.size, dims))
            x_r = _minimum_jerk(t, x0, xf, eta_j)
            parameters: dict[str, Any] = {"duration_s": float(eta_j)}
        else:
            mu_j = mu_h + (0.0 - mu_h) * 0.6 ** (j - n_eta + 1) * np.ones(dims) + rng.normal(0.0, 2e-5, dims)
            f_d = sign * magnitude[:, None] * direction
            x_r = mu_j * f_d + _minimum_jerk(t, x0, xf, eta_j)  # x_r = μ_j f_d + x̂_h (Eq. (36))
            parameters = {"duration_s": float(eta_j), "gain_m_per_n": mu_j.tolist()}
        lag = max(1, round(0.01 * rate_hz))
        x = np.vstack([np.repeat(x_r[:1], lag, axis=0), x_r[:-lag]])  # the handle trails x_r by 10 ms
        tremor = 0.4 * np.sin(2 * np.pi * 8.0 * t + rng.uniform(0, 2 * np.pi))[:, None] * np.ones(dims)
        f_true = -k_h * (x - x_h) + tremor  # f_h = −k_h (x − x_h)
        f_h = f_true + rng.normal(0.0, 0.5, size=f_true.shape)
        metrics = iteration_metrics(t, x, f_h, f_d, f_true_n=f_true)
        traces = {"t_s": t, "x_m": x, "x_r_m": x_r, "f_h_n": f_h, "f_d_n": f_d, "f_true_n": f_true}
        if not arrays:
            traces = {k: v.tolist() for k, v in traces.items()}
        iterations.append(
            {
                "index": j + 1,
                "phase": phase,
                "duration_s": float(t[-1] - t[0]),
                "performance_index": performance_index_ilc(t, f_h - f_d),
                "force_error_rms_n": metrics["force_error_rms_n"],
                "true_force_error_rms_n": metrics["true_force_error_rms_n"],
                "parameters": parameters,
                "metrics": metrics,
                "traces": traces,
            }
        )
    estimates: dict[str, Any] = {"duration_s": float(eta_j)}
    if n_iterations > n_eta:
        estimates["gain_m_per_n"] = mu_j.tolist()
        estimates["stiffness_n_per_m"] = (-1.0 / mu_j).tolist()
    return {
        "id": session_id,
        "patient": {"code": patient_code, "display_name": "Jane Doe"},
        "therapist": "Dr. A. Rivera",
        "created_at": created_at,
        "method": "paper-ilc",
        "status": "completed",
        "prescription": {
            "name": "Elbow extension, gentle assist" if mode == "assistive" else "Elbow extension, resist",
            "mode": mode,
            "profile": {"kind": "sine", "amplitude_n": 5, "omega_rad_s": omega},
        },
        "dims": dims,
        "iterations": iterations,
        "estimates": estimates,
    }


def main() -> None:
    from server.reports.render import render_session_report

    session = synthetic_session(n_iterations=30, dims=2, rate_hz=1000.0, iteration_s=10.0)
    start = time.perf_counter()
    render_session_report(session)  # first call: font parsing, matplotlib caches
    cold = time.perf_counter() - start
    times = []
    for _ in range(3):
        start = time.perf_counter()
        pdf = render_session_report(session)
        times.append(time.perf_counter() - start)
    print(
        f"session report, 30 iterations x 2-D x 10 s at 1 kHz: best {min(times):.2f} s, "
        f"worst {max(times):.2f} s over {len(times)} runs, first call {cold:.2f} s (target < 3 s); "
        f"{len(pdf) / 1024:.0f} KiB"
    )


if __name__ == "__main__":
    main()
