"""Which sessions complete when a stiff arm moves at a steady tempo off the window's.

1-D, a 0.23 m reach whose duration is 0.6-1.35x the 1.5 s window, arms of 100-800 N/m, an assistive
3 N sine, 0.3 N sensor noise; each cell: ``ok hH E`` (completed after H safety halts, final true
force error E [N]) or ``ended@J`` (the supervisor halted three movements in a row after J completed
iterations). ``python examples/stiff_tempo_sweep.py [method] [speed_variation]``.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from controller.errors import SafetyLimitError
from controller.session import SessionRun

STIFFNESS = (100.0, 200.0, 400.0, 800.0)
RATIOS = (0.6, 0.75, 0.9, 1.0, 1.15, 1.35)
WINDOW_S = 1.5


def scenario(method: str, stiffness: float, ratio: float, speed_variation: float) -> dict[str, Any]:
    duration = WINDOW_S * ratio
    return {
        "seed": 3, "dims": 1, "iterations": 6, "iteration_s": WINDOW_S,
        "patient": {"stiffness_n_per_m": stiffness,
                    "motion": {"kind": "minimum_jerk", "start_m": [0.02], "goal_m": [0.25], "duration_s": duration},
                    "speed_variation": speed_variation, "sensor_noise_n": 0.3},
        "prescription": {"mode": "assistive",
                         "profile": {"kind": "sine", "amplitude_n": 3.0, "omega_rad_s": math.pi / duration}},
        "learner": {"method": method},
    }


def cell(method: str, stiffness: float, ratio: float, speed_variation: float) -> str:
    run = SessionRun(scenario(method, stiffness, ratio, speed_variation))
    halts, last = 0, None
    try:
        while run.completed < run.total:
            record = run.run_iteration()
            if record["stopped"]:
                halts += 1
            else:
                last = record["true_force_error_rms_n"]
    except SafetyLimitError:
        return f"ended@{run.completed}"
    return f"ok h{halts} {last:.3f}"


def main(method: str = "best", speed_variation: float = 0.0) -> dict[float, list[str]]:
    print(f"{method}, speed variation ±{speed_variation:g}; columns: reach / window = "
          + " ".join(f"{r:g}" for r in RATIOS))
    table = {}
    for k in STIFFNESS:
        table[k] = [cell(method, k, r, speed_variation) for r in RATIOS]
        print(f"K = {k:5.0f} N/m " + " | ".join(f"{c:>12s}" for c in table[k]))
    done = sum(c.startswith("ok") for row in table.values() for c in row)
    print(f"{done} of {len(STIFFNESS) * len(RATIOS)} sessions complete")
    return table


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "best", float(sys.argv[2]) if len(sys.argv) > 2 else 0.0)
