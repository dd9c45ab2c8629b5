"""``best`` against a patient whose speed changes from one movement to the next.

Oracle: convergence on seeded scenarios. The issue's bar: with 0.5 N sensor noise the true force
error is <= 0.1 N (1-D) / 0.2 N (2-D) by the 3rd iteration with the prescribed force on, and with a
+-20 % tempo change per movement it stays within 2x of that.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.session import SessionRun

ILC_CASE2 = {"mode": "resistive", "profile": {"kind": "sine", "amplitude_n": 5.0, "omega_rad_s": np.pi / 2}}


def _irregular_2d() -> dict:
    t = np.linspace(0.0, 10.0, 501)
    ph = t / 10.0
    s = 10 * ph**3 - 15 * ph**4 + 6 * ph**5
    x = 0.05 + 0.2 * s + 0.01 * np.sin(3 * np.pi * ph) * np.sin(np.pi * ph)
    y = 0.12 + 0.1 * s + 0.03 * np.sin(2 * np.pi * ph)
    return {"kind": "samples", "t_s": t.tolist(), "x_m": np.stack([x, y], axis=1).tolist()}


def _run(scenario: dict) -> list[dict]:
    run = SessionRun(scenario)
    return [run.run_iteration() for _ in range(run.total)]


def _third_prescribed(records: list[dict]) -> list[float]:
    prescribed = [r for r in records if r["prescribed"]]
    return [r["true_force_error_rms_n"] for r in prescribed[2:]]


@pytest.mark.parametrize("seed", [3, 5])
@pytest.mark.parametrize("variation, bound", [(0.0, 0.1), (0.2, 0.2)])
def test_best_1d_tempo(seed: int, variation: float, bound: float) -> None:
    records = _run({
        "seed": seed, "iterations": 6,
        "patient": {"sensor_noise_n": 0.5, "speed_variation": variation},
        "prescription": ILC_CASE2,
        "learner": {"method": "best", "options": {"eta0": 1.5}},
    })
    assert len(records) <= 6
    errors = _third_prescribed(records)
    assert errors and max(errors) <= bound, errors
    if variation:
        assert any(abs(r["speed_factor"] - 1) > 0.05 for r in records)


def test_best_2d_tempo() -> None:
    records = _run({
        "seed": 1, "dims": 2, "iterations": 5, "demonstrations": 5,
        "patient": {"stiffness_n_per_m": [[200, 30], [30, 150]], "motion": _irregular_2d(),
                    "sensor_noise_n": 0.5, "speed_variation": 0.2},
        "prescription": {"mode": "resistive", "profile": {"kind": "constant", "magnitude_n": 4.0}},
        "learner": {"method": "best"},
    })
    errors = _third_prescribed(records)
    assert errors and max(errors) <= 0.4, errors


def test_tracking_beats_the_clock_when_the_tempo_changes() -> None:
    base = {
        "seed": 3, "iterations": 5,
        "patient": {"sensor_noise_n": 0.5, "speed_variation": 0.2},
        "prescription": ILC_CASE2,
    }
    tracked = _third_prescribed(_run({**base, "learner": {"method": "best", "options": {"eta0": 1.5}}}))
    clock = _third_prescribed(_run({**base, "learner": {"method": "best", "options": {"eta0": 1.5, "phase_tracking": False}}}))
    assert np.mean(tracked) < 0.25 * np.mean(clock)
