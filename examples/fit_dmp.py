"""Fit a DMP to five demonstrations and roll it out, at the demonstrations' pace and slower.

The demonstrations are free movements of the virtual patient of dmp-trajectory-learning §III-A's
2-D cases (an irregular 10 s path, recorded at 50 Hz with a little motor variability); the DMP has
the paper's 2-D gains (alpha = 3.30, beta = 5.34, c = 4.94) and tau = 10 s. Prints how far the
rollout is from the demonstrations' mean and from the goal, and where a rollout with tau = 15 s
(temporal scaling, the same weights) is at t = 10 s and at its end.

Run: ``python examples/fit_dmp.py``.
"""

from __future__ import annotations

import numpy as np

from controller import dmp
from controller.reproduce import dmp_scenario


def main() -> dict[str, float]:
    demos = dmp_scenario("c", "paper-dmp")["demonstration_data"]
    ts = [np.asarray(d["t_s"]) for d in demos]
    xs = [np.asarray(d["x_m"]) for d in demos]
    model = dmp.fit(ts, xs, n_basis=10, alpha=3.30, beta=5.34, c=4.94)
    t = np.arange(0.0, model.tau + 0.5e-3, 1e-3)  # 1 kHz, the H-MAN's control rate
    z = dmp.rollout(model, t)
    mean_demo = np.mean([np.stack([np.interp(t, tt, x[:, d]) for d in range(2)], axis=1) for tt, x in zip(ts, xs, strict=True)],
                        axis=0)
    err = float(np.sqrt(np.mean(np.sum((z - mean_demo) ** 2, axis=1))))
    goal_gap = float(np.linalg.norm(z[-1] - model.goal))
    slow = dmp.rollout(model, np.arange(0.0, 15.0 + 0.5e-3, 1e-3), tau=15.0)
    print(f"DMP: {model.n_dims} dims x {model.n_basis} weights, tau = {model.tau:.2f} s")
    print(f"  RMS distance from the demonstrations' mean: {err * 1e3:.2f} mm")
    print(f"  distance from the goal at t = tau: {goal_gap * 1e3:.2f} mm")
    print(f"  tau = 15 s: at t = 10 s the hand is at {np.round(slow[10000], 4).tolist()} m, "
          f"at 15 s at {np.round(slow[-1], 4).tolist()} m (goal {np.round(model.goal, 4).tolist()} m)")
    print(f"  weights (flat, x then y): {np.round(model.weights_flat, 2).tolist()}")
    return {"rms_error_m": err, "goal_gap_m": goal_gap}


if __name__ == "__main__":
    main()
