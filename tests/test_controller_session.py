"""The iteration record tells how long the commanded reference was held at the plate's edge.

Oracle: the physics of the task. Holding ``f_h = -F`` against an arm of stiffness ``k`` needs the
handle ``F / k`` ahead of the intended path, so the prescription cannot be delivered while
``x_h(t) + F / k`` lies beyond the plate less ``WORKSPACE_MARGIN_M``: the clamped time is the count
of those ticks, one control period each (to the learner's estimate of ``k`` and, with a
changing tempo, of the phase). A feasible prescription never touches the edge: 0.0. Whoever clips
the reference — the session's clamp, or ``best`` keeping its own target on the plate — the
record counts it.

The infeasible case: a 1-D reach 0.02 -> 0.33 m against an arm of 100 N/m with an assistive constant
5 N: the handle would have to reach 0.38 m at the end of the reach, past the plate's 0.342 m.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from controller.hman import WORKSPACE_M, WORKSPACE_MARGIN_M
from controller.minjerk import minimum_jerk
from controller.scenario import run
from controller.session import SessionRun

HZ = 1000
EDGE = WORKSPACE_M[0, 1] - WORKSPACE_MARGIN_M


def _scenario(
    *, goal: float = 0.33, mode: str = "assistive", speed_variation: float = 0.0, **kw: Any
) -> dict:
    return {
        "seed": 0,
        "iterations": 4,
        "patient": {
            "stiffness_n_per_m": 100.0,
            "motion": {"kind": "minimum_jerk", "start_m": [0.02], "goal_m": [goal], "duration_s": 1.0},
            "speed_variation": speed_variation,
        },
        "prescription": {"mode": mode, "profile": {"kind": "constant", "magnitude_n": 5.0}},
        "learner": {"method": "best"},
        **kw,
    }


def _on_edge_s(record: dict[str, Any], end: int | None = None) -> float:
    x_r = np.asarray(record["traces"]["x_r_m"])[:end]
    return int(np.count_nonzero(np.any(x_r == EDGE, axis=1))) / HZ


def _undeliverable_s(record: dict[str, Any]) -> float:
    """The oracle: ticks at which x_h + F / k lies past the edge (this iteration's tempo)."""
    t = np.asarray(record["traces"]["t_s"])
    x_h = minimum_jerk(t / record["speed_factor"], np.array([0.02]), np.array([0.33]), 1.0)[:, 0]
    return int(np.count_nonzero(x_h + 5.0 / 100.0 > EDGE)) / HZ


@pytest.mark.parametrize("tracked", [False, True], ids=["clock", "phase-tracked"])
def test_an_infeasible_prescription_reports_the_time_held_at_the_edge(tracked: bool) -> None:
    session = SessionRun(_scenario(speed_variation=0.1 if tracked else 0.0))
    records = []
    for _ in range(session.total):
        plan = session.prepare().plan
        records.append(session.run_iteration())
        if plan.prescribed:  # the learner's own reference, once the arm is identified
            assert bool(plan.plan.get("tracking")) is tracked
    first, *learning = records
    assert first["phase"] == "identification" and first["reference_clamped_s"] == 0.0  # f_d = 0: on the plate
    assert learning and all(not r["stopped"] for r in learning)
    for r in learning:
        assert r["reference_clamped_s"] > 0.1
        assert r["reference_clamped_s"] == pytest.approx(_undeliverable_s(r), abs=0.03 if tracked else 0.01)
        assert r["reference_clamped_s"] >= _on_edge_s(r)  # every tick on the edge is counted
        assert np.asarray(r["traces"]["x_r_m"]).max() <= EDGE


def test_a_feasible_prescription_reports_zero() -> None:
    """The README's default scenario (ilc §IV, resistive sine on a 0.02 -> 0.32 m reach) stays on the plate."""
    summary = run({"seed": 0, "iterations": 4, "learner": {"method": "best"}}, with_metrics=False)
    assert [it["reference_clamped_s"] for it in summary["iterations"]] == [0.0] * 4  # summary.json carries it


def test_fixed_impedance_follows_the_intended_path_and_is_never_clamped() -> None:
    summary = run({**_scenario(), "learner": {"method": "fixed-impedance"}}, with_metrics=False)
    assert [it["reference_clamped_s"] for it in summary["iterations"]] == [0.0] * 4


def test_a_stopped_iteration_counts_the_edge_only_until_the_stop() -> None:
    """After a stop the reference freezes at the handle: that hold is not a clamp."""
    whole = SessionRun(_scenario())
    whole.run_iteration()
    full = whole.run_iteration()
    on_edge = np.flatnonzero(np.any(np.asarray(full["traces"]["x_r_m"]) == EDGE, axis=1))
    stop_at = int(on_edge[0]) + 49  # 50 ticks into the clamp

    cut = SessionRun(_scenario())
    cut.run_iteration()
    stopped = cut.run_iteration(stop_at=stop_at)
    assert stopped["stopped"] and stopped["stop_reason"] == "stop"
    assert stopped["reference_clamped_s"] == pytest.approx(_on_edge_s(full, stop_at + 1), abs=0.5 / HZ)
    assert 0.0 < stopped["reference_clamped_s"] < full["reference_clamped_s"]
