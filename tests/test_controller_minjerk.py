"""Minimum-jerk reach (ilc-prescribed-force Eq. (39)), :mod:`controller.minjerk`.

Oracles: the boundary conditions that define the minimum-jerk polynomial (x, x', x'' fixed at both
ends), the rest position past the movement's end (the raw polynomial would overshoot), the closed-form
derivatives against central finite differences of the position, and the duration gradient against a
finite difference in the duration.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.errors import InputError
from controller.minjerk import minimum_jerk, minimum_jerk_derivatives, minimum_jerk_duration_gradient

START = np.array([0.05, 0.30])
GOAL = np.array([0.25, 0.10])
ETA = 1.3


def _poly(tau: float) -> np.ndarray:
    """Eq. (39) evaluated without any clipping (what the model must *not* do past tau = 1)."""
    return (START - GOAL) * (15 * tau**4 - 6 * tau**5 - 10 * tau**3) + START


def test_boundary_values_and_midpoint() -> None:
    x = minimum_jerk([0.0, ETA / 2, ETA], START, GOAL, ETA)
    assert x.shape == (3, 2)
    np.testing.assert_allclose(x[0], START, rtol=0, atol=1e-15)
    np.testing.assert_allclose(x[2], GOAL, rtol=0, atol=1e-15)
    # the profile is point-symmetric about its midpoint
    np.testing.assert_allclose(x[1], 0.5 * (START + GOAL), rtol=0, atol=1e-15)


def test_zero_velocity_and_acceleration_at_both_ends() -> None:
    _, v, a = minimum_jerk_derivatives([0.0, ETA], START, GOAL, ETA)
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)
    # and the position itself is flat there (one-sided differences of the position, not the formula)
    h = 1e-4
    x = minimum_jerk([0.0, h, 2 * h, ETA - 2 * h, ETA - h, ETA], START, GOAL, ETA)
    v0 = (-3 * x[0] + 4 * x[1] - x[2]) / (2 * h)
    v1 = (3 * x[5] - 4 * x[4] + x[3]) / (2 * h)
    # |x'| near an end grows like 30 |d| (t/eta)^2 / eta; at h = 1e-4 that is ~4e-7 m/s
    assert np.all(np.abs(v0) < 1e-6) and np.all(np.abs(v1) < 1e-6)
    # the velocity peaks mid-way at 15/8 |d| / eta (a check that v is not trivially zero)
    _, vmid, _ = minimum_jerk_derivatives([ETA / 2], START, GOAL, ETA)
    np.testing.assert_allclose(vmid[0], 15 / 8 * (GOAL - START) / ETA, rtol=1e-14)


def test_past_the_end_the_hand_rests_at_the_goal_not_on_the_polynomial() -> None:
    t = np.array([1.2 * ETA, 1.5 * ETA, 3.0 * ETA])
    x, v, a = minimum_jerk_derivatives(t, START, GOAL, ETA)
    np.testing.assert_array_equal(x, np.broadcast_to(GOAL, x.shape))
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)
    np.testing.assert_array_equal(minimum_jerk(t, START, GOAL, ETA), x)
    # the raw polynomial is far off there (at tau = 1.5 it has travelled 3.375 times the distance)
    assert np.linalg.norm(_poly(1.5) - GOAL) > 0.5
    # before the start the hand rests at the start
    np.testing.assert_array_equal(minimum_jerk([-0.5], START, GOAL, ETA)[0], START)


def test_derivatives_match_finite_differences_of_the_position() -> None:
    h = 1e-5
    t = np.linspace(0.05, ETA - 0.05, 37)
    _, v, a = minimum_jerk_derivatives(t, START, GOAL, ETA)
    xp, xm, x0 = (minimum_jerk(t + s, START, GOAL, ETA) for s in (h, -h, 0.0))
    v_fd = (xp - xm) / (2 * h)
    a_fd = (xp - 2 * x0 + xm) / h**2
    # central differences: truncation h^2/6 |x'''| ~ 1e-10 m/s; rounding ~ eps |x| / h ~ 1e-11
    np.testing.assert_allclose(v, v_fd, rtol=0, atol=1e-8)
    # second difference: rounding ~ 4 eps |x| / h^2 ~ 1e-5 m/s^2
    np.testing.assert_allclose(a, a_fd, rtol=0, atol=5e-4)


def test_duration_gradient_matches_finite_differences() -> None:
    t = np.linspace(0.0, 1.5 * ETA, 61)  # also past the end, where the gradient is 0
    g = minimum_jerk_duration_gradient(t, START, GOAL, ETA)
    h = 1e-6
    fd = (minimum_jerk(t, START, GOAL, ETA + h) - minimum_jerk(t, START, GOAL, ETA - h)) / (2 * h)
    assert g.shape == (61, 2)
    np.testing.assert_allclose(g, fd, rtol=0, atol=1e-8)
    assert np.abs(g).max() > 0.1  # non-trivial: a slower reach lags by up to ~0.2 m/s of duration


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"duration": 0.0}, "duration"),
        ({"duration": float("nan")}, "duration"),
        ({"goal": [0.1, 0.2, 0.3]}, "goal"),
        ({"start": [np.nan, 0.1]}, "start"),
        ({"t": [[0.0, 1.0]]}, "t"),
        ({"t": [0.0, np.inf]}, "t"),
    ],
)
def test_bad_inputs_name_their_field(kwargs: dict, field: str) -> None:
    args = {"t": [0.0, 0.5], "start": START, "goal": GOAL, "duration": ETA, **kwargs}
    with pytest.raises(InputError, match=rf"^{field}:") as exc:
        minimum_jerk(args["t"], args["start"], args["goal"], args["duration"])
    assert exc.value.field == field
