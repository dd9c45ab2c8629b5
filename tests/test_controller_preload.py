"""A law non-zero at t = 0 is felt from the movement's first tick: the arm is pre-loaded at rest.

During the rest before a movement the robot holds the iteration's first setpoint (reference and
fed-forward force); the handle starts where the impedance loop balances the hand at rest
(``session._rest_position``), and ``best`` plans its reference's start for the prescribed force
instead of tapering it in after the start (where a constant 3 N assist on a 400 N/m arm left
0.53 N RMS of start transient in every iteration).

Oracles: the closed loop itself (held long enough at that setpoint, the simulated handle settles
where ``_rest_position`` says); the robot's force limit; the prescribed force at the first tick.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from controller.hman import IterationInputs, RobotParams, simulate_iteration
from controller.session import SessionRun, _rest_position


def _settled(
    robot: RobotParams, K: np.ndarray, x_h0: np.ndarray, x_r0: np.ndarray, f_d0: np.ndarray
) -> np.ndarray:
    """The handle after 20 s of the loop held at (x_r0, f_d0) against the hand at x_h0."""
    t = np.arange(20001) / 1000.0
    n, d = t.shape[0], x_h0.shape[0]
    const = lambda v: np.tile(v, (n, 1))  # noqa: E731
    zeros = np.zeros((n, d))
    inp = IterationInputs(t, const(x_r0), zeros, zeros, const(f_d0), const(x_h0), zeros, zeros, K)
    return simulate_iteration(robot, inp, x_h0.copy()).position[-1]


def test_the_rest_position_is_where_the_loop_settles_1d_and_2d() -> None:
    robot = RobotParams()
    cases = [
        (np.array([[400.0]]), np.array([0.02]), np.array([0.0275]), np.array([-3.0])),
        (
            np.array([[300.0, 40.0], [40.0, 150.0]]),
            np.array([0.10, 0.12]),
            np.array([0.108, 0.115]),
            np.array([-2.0, 1.5]),
        ),
    ]
    for K, x_h0, x_r0, f_d0 in cases:
        x0 = _rest_position(robot, K, x_h0, x_r0, f_d0)
        np.testing.assert_allclose(x0, _settled(robot, K, x_h0, x_r0, f_d0), atol=1e-7)
        assert not np.allclose(x0, x_h0)  # the arm is displaced: pre-loaded


def test_a_setpoint_at_the_hand_without_force_leaves_the_handle_there_exactly() -> None:
    x_h0 = np.array([0.0312])
    x0 = _rest_position(RobotParams(), np.array([[400.0]]), x_h0, x_h0.copy(), np.zeros(1))
    assert np.array_equal(x0, x_h0) and x0 is not x_h0


def test_the_pre_load_is_bounded_by_the_robots_force_limit() -> None:
    robot = RobotParams()
    K, x_h0 = np.array([[800.0]]), np.array([0.02])
    x0 = _rest_position(robot, K, x_h0, np.array([0.08]), np.array([-5.0]))  # unbounded: ~48 N
    assert abs(float(K[0, 0] * (x_h0[0] - x0[0]))) == np.float64(robot.max_force_n)


def _constant_assist(speed_variation: float) -> dict[str, Any]:
    return {
        "seed": 1,
        "dims": 1,
        "iterations": 6,
        "learner": {"method": "best", "options": {}},
        "patient": {
            "stiffness_n_per_m": 400.0,
            "motion": {"kind": "minimum_jerk", "start_m": [0.02], "goal_m": [0.25], "duration_s": 1.5},
            "speed_variation": speed_variation,
            "sensor_noise_n": 0.3,
        },
        "prescription": {"mode": "assistive", "profile": {"kind": "constant", "magnitude_n": 3.0}},
    }


def test_best_meets_a_constant_law_from_the_first_tick() -> None:
    run = SessionRun(_constant_assist(0.0))
    records = [run.run_iteration() for _ in range(6)]
    assert records[0]["phase"] == "identification"
    third = records[3]  # the 3rd prescribed iteration
    tr = third["traces"]
    e = (tr["f_true_n"] - tr["f_d_n"])[:, 0]
    assert tr["f_d_n"][0, 0] == -3.0
    assert abs(e[0]) < 0.1  # the prescribed force is there at the start (it was 3 N off)
    assert np.sqrt(np.mean(e[:50] ** 2)) < 0.1  # and through the first 50 ms (it was 2.65 N RMS)
    assert third["true_force_error_rms_n"] < 0.05  # (it was 0.53 N)
    # the hand itself rests where it did: the handle starts off it by the pre-load, 3 N / 400 N/m
    assert abs((tr["x_h_m"][0, 0] - tr["x_m"][0, 0]) * 400.0 - -3.0) < 0.1


def test_best_with_a_varying_tempo_and_a_constant_law_stays_under_a_quarter_newton() -> None:
    run = SessionRun(_constant_assist(0.15))
    errors = [run.run_iteration()["true_force_error_rms_n"] for _ in range(6)]
    assert max(errors[3:]) < 0.25, errors  # (it was 0.53-0.63 N)
