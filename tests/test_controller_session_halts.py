"""Safety halts in a row survive a save and resume of the session.

A session gives up after ``SessionRun.MAX_CONSECUTIVE_HALTS`` (3) safety halts in a row, and the
``a``-th retry of iteration ``j`` draws its movement from ``default_rng([seed, j, a])``. Both hang on
the count of halts in a row, which the learner-state JSON carries (``_consecutive_halts``, beside
``_completed``).

Oracles: the uninterrupted run. A session saved after two halts and resumed from the JSON gives up
at the next halt, as the uninterrupted one does (a resume that forgot the count would allow three
more, and replay the draw that halted first); and one whose third attempt succeeds produces,
resumed, exactly the uninterrupted run's records (the same draws, bit for bit).

The scenarios: fixed-impedance (the reference is the nominal path, whatever the patient does) on a
patient whose reach of 0.3 m lasts 0.4-0.6 s, ±50 % from movement to movement: the quick ones pull
the handle away from the slow reference with more than 20 N for 50 ms, and the supervisor halts
them (``stop_reason == "force"``). Which attempts halt was read off the seeded runs below.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from controller.errors import SafetyLimitError
from controller.session import SessionRun


def _scenario(seed: int, duration_s: float) -> dict[str, Any]:
    return {
        "seed": seed,
        "dims": 1,
        "iterations": 4,
        "iteration_s": 1.0,
        "learner": {"method": "fixed-impedance", "options": {}},
        "patient": {
            "motion": {"kind": "minimum_jerk", "start_m": [0.02], "goal_m": [0.32], "duration_s": duration_s},
            "speed_variation": 0.5,
        },
        "prescription": {"mode": "none", "profile": {"kind": "constant", "magnitude_n": 0.0}},
    }


def _saved(run: SessionRun) -> dict[str, Any]:
    return json.loads(json.dumps(run.learner_state()))  # as the server stores it: JSON text


def _same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert (a["index"], a["stopped"], a["stop_reason"]) == (b["index"], b["stopped"], b["stop_reason"])
    assert a["speed_factor"] == b["speed_factor"]
    assert a["true_force_error_rms_n"] == b["true_force_error_rms_n"]
    for k in ("x_m", "x_h_m", "f_h_n"):
        np.testing.assert_array_equal(a["traces"][k], b["traces"][k])


def test_the_learner_state_carries_the_halts_in_a_row() -> None:
    run = SessionRun(_scenario(2, 0.4))
    assert run.learner_state()["_consecutive_halts"] == 0
    outcomes = [run.run_iteration()["stopped"] for _ in range(3)]
    assert outcomes == [False, False, True]  # iteration 3's first attempt halts
    assert _saved(run)["_consecutive_halts"] == 1 and _saved(run)["_completed"] == 2
    resumed = SessionRun(_scenario(2, 0.4), learner_state=_saved(run))
    assert resumed.consecutive_halts == 1 and resumed.completed == 2
    assert "_consecutive_halts" not in resumed.state  # a session counter, not the learner's


def test_a_session_halted_twice_saved_and_resumed_gives_up_at_the_next_halt() -> None:
    sc = _scenario(2, 0.4)
    straight = SessionRun(sc)
    records = [straight.run_iteration() for _ in range(4)]
    assert [(r["index"], r["stop_reason"]) for r in records] == [
        (1, None),
        (2, None),
        (3, "force"),
        (3, "force"),
    ]
    third_draw = straight.prepare().speed_factor  # the third attempt at iteration 3
    with pytest.raises(SafetyLimitError, match=r"^session: .*halted 3 iterations in a row \(force\)"):
        straight.run_iteration()

    run = SessionRun(sc)
    for _ in range(4):
        run.run_iteration()
    assert run.consecutive_halts == 2
    resumed = SessionRun(sc, learner_state=_saved(run))  # e.g. after a server restart
    assert resumed.consecutive_halts == 2
    assert resumed.prepare().speed_factor == third_draw  # the retry draws the uninterrupted run's movement
    with pytest.raises(SafetyLimitError, match=r"^session: .*halted 3 iterations in a row \(force\)"):
        resumed.run_iteration()


def test_a_resumed_retry_draws_what_the_uninterrupted_run_draws() -> None:
    sc = _scenario(1, 0.6)
    straight = SessionRun(sc)
    records = []
    while straight.completed < straight.total:
        records.append(straight.run_iteration())
    # iteration 3 halts twice, then its third attempt completes
    assert [(r["index"], r["stop_reason"]) for r in records] == [
        (1, None),
        (2, None),
        (3, "force"),
        (3, "force"),
        (3, None),
        (4, None),
    ]
    assert len({r["speed_factor"] for r in records[2:5]}) == 3  # each retry is another movement

    run = SessionRun(sc)
    for _ in range(4):
        run.run_iteration()
    resumed = SessionRun(sc, learner_state=_saved(run))
    rest = []
    while resumed.completed < resumed.total:
        rest.append(resumed.run_iteration())
    assert len(rest) == 2
    for a, b in zip(rest, records[4:], strict=True):
        _same(a, b)
    assert resumed.learner_state() == straight.learner_state()
    assert resumed.consecutive_halts == 0  # a completed iteration ends the run of halts


# -- best: a halted identification is retried following the patient ------------------------------
# A stiff arm (400 N/m) whose reach lasts 25 % less than the 1.5 s window: iteration 1's force-free
# identification, timed by the clock, holds the hand back with over 20 N and is halted. The retry is
# told it is one (``_consecutive_halts``) and tracks the phase from the handle force on the prior
# stiffness, so the reference follows the patient; its handle error is not learned as the loop's lag.
# Oracle: the same session without phase tracking gives up after three halts.


def _stiff_fast(stiffness: float = 400.0, duration_s: float = 1.125, **options: Any) -> dict[str, Any]:
    return {
        "seed": 3,
        "dims": 1,
        "iterations": 6,
        "iteration_s": 1.5,
        "learner": {"method": "best", "options": options},
        "patient": {
            "stiffness_n_per_m": stiffness,
            "motion": {"kind": "minimum_jerk", "start_m": [0.02], "goal_m": [0.25], "duration_s": duration_s},
            "speed_variation": 0.0,
            "sensor_noise_n": 0.3,
        },
        "prescription": {
            "mode": "assistive",
            "profile": {"kind": "sine", "amplitude_n": 3.0, "omega_rad_s": float(np.pi / duration_s)},
        },
    }


def test_best_retries_a_halted_identification_following_the_patient() -> None:
    run = SessionRun(_stiff_fast())
    first = run.run_iteration()
    assert (first["index"], first["phase"], first["stop_reason"]) == (1, "identification", "force")
    retry = run.prepare()
    assert retry.plan.phase == "identification" and retry.plan.plan["tracking"]
    records = [first]
    while run.completed < run.total:
        records.append(run.run_iteration())
    assert [r["stopped"] for r in records] == [True] + [False] * 6  # one halt, then every iteration
    assert max(abs(float(np.max(r["traces"]["f_true_n"]))) for r in records[1:]) < 20.0
    assert records[-1]["true_force_error_rms_n"] < 0.1
    assert abs(run.estimates()["stiffness_n_per_m"] - 400.0) < 20.0
    assert "_consecutive_halts" not in run.state  # the session's count, told, not kept

    # a resume after the halt plans the same tracked retry: the records are the uninterrupted run's
    halted = SessionRun(_stiff_fast())
    halted.run_iteration()
    resumed = SessionRun(_stiff_fast(), learner_state=_saved(halted))
    rest = []
    while resumed.completed < resumed.total:
        rest.append(resumed.run_iteration())
    for a, b in zip(rest, records[1:], strict=True):
        _same(a, b)
    assert "_consecutive_halts" not in resumed.state


def test_a_retried_identification_of_a_slow_stiff_arm_finds_its_duration() -> None:
    """An 800 N/m arm whose reach lasts 2.025 s, 35 % past the 1.5 s window. Tracked, the reference
    follows the hand so closely that the force is little more than the 2 mm probe's 1.6 N, and the
    profile cost over the duration has a narrow dip at the truth beside a broad shallow one at the
    bracket's short end: the retried identification searches a 4x finer grid (the 41-point one
    settled on 0.64 s with K^ < 5 N/m, and the next iteration halted with 32 N)."""
    run = SessionRun(_stiff_fast(800.0, 2.025))
    records = []
    while run.completed < run.total:
        records.append(run.run_iteration())
    assert [r["stopped"] for r in records] == [True] + [False] * 6
    est = run.estimates()
    assert abs(est["duration_s"] - 2.025) < 0.02 and abs(est["stiffness_n_per_m"] - 800.0) < 40.0
    assert records[-1]["true_force_error_rms_n"] < 0.1


def test_without_phase_tracking_the_stiff_fast_patient_ends_the_session() -> None:
    run = SessionRun(_stiff_fast(phase_tracking=False))
    with pytest.raises(SafetyLimitError, match=r"halted 3 iterations in a row \(force\)"):
        while run.completed < run.total:
            run.run_iteration()
    assert run.completed == 0
