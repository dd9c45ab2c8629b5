"""controller.smoothing.savgol against its oracle, ``scipy.signal.savgol_filter(mode="interp")``."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from controller.smoothing import FFT_WINDOW, savgol, savgol_derivatives


@pytest.mark.parametrize(
    ("n", "window", "order", "deriv", "delta", "shape"),
    [
        (1001, 25, 3, 1, 1e-3, (2,)),  # a reference table's velocity (plans)
        (10001, 25, 3, 2, 1e-3, (1,)),  # its acceleration
        (31, 31, 3, 0, 0.01, (2,)),  # one window covers the whole demonstration
        (100, 7, 2, 1, 0.1, ()),  # 1-D input
        (50, 5, 4, 2, 1.0, (3,)),  # the highest order a 5-sample window allows
        (10001, 301, 3, 0, 1e-3, (2,)),  # a 10 s demonstration at 1 kHz (a long window: by FFT)
        (10001, 301, 3, 2, 1e-3, (2,)),
        (2000, 65, 3, 1, 1e-3, ()),
    ],
)
def test_savgol_equals_scipy_interp_mode(n, window, order, deriv, delta, shape) -> None:
    x = np.random.default_rng(n + window).normal(size=(n, *shape)).cumsum(axis=0)
    expected = scipy.signal.savgol_filter(x, window, order, deriv=deriv, delta=delta, axis=0, mode="interp")
    got = savgol(x, window, order, deriv, delta)
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-11 * np.abs(expected).max())


def test_savgol_differentiates_a_cubic_exactly() -> None:
    """A cubic is its own order-3 fit: derivatives are exact, edges included."""
    t = np.linspace(0.0, 2.0, 201)
    x = (1.0 - 2.0 * t + 0.5 * t**3)[:, None]
    dt = t[1] - t[0]
    np.testing.assert_allclose(savgol(x, 11, 3, 1, dt)[:, 0], -2.0 + 1.5 * t**2, atol=1e-9)
    np.testing.assert_allclose(savgol(x, 11, 3, 2, dt)[:, 0], 3.0 * t, atol=1e-7)


def test_savgol_rejects_an_even_or_too_long_window() -> None:
    with pytest.raises(ValueError, match="odd window"):
        savgol(np.zeros((20, 1)), 6, 3)
    with pytest.raises(ValueError, match="odd window"):
        savgol(np.zeros((5, 1)), 7, 3)


def _oracle_spline(phase: np.ndarray, xs: np.ndarray):
    """``scipy.interpolate.CubicSpline`` at rest at the start and, at the end, with the slope of the
    quadratic through the last three samples (Lagrange's derivative at the last knot)."""
    import scipy.interpolate

    p0, p1, p2 = phase[-3], phase[-2], phase[-1]
    end = (xs[-3] * (p2 - p1) / ((p0 - p1) * (p0 - p2)) + xs[-2] * (p2 - p0) / ((p1 - p0) * (p1 - p2))
           + xs[-1] * (2 * p2 - p0 - p1) / ((p2 - p0) * (p2 - p1)))
    return scipy.interpolate.CubicSpline(phase, xs, axis=0, bc_type=((1, np.zeros(xs.shape[1])), (1, end)))


def test_uniform_clamped_spline_equals_scipy_cubic_spline() -> None:
    """controller.plans' spline of a uniform phase grid against its oracle, a ``CubicSpline`` with
    the same end conditions (:func:`_oracle_spline`): values and two derivatives, at the knots,
    between them and at both ends; a non-uniform grid goes to CubicSpline itself."""

    from controller.plans import _clamped_spline

    rng = np.random.default_rng(0)
    for phase in (np.linspace(0.0, 1.0, 1001), np.linspace(0.0, 1.0, 5), np.sort(rng.uniform(0.0, 1.0, 50))):
        xs = rng.normal(size=(phase.shape[0], 2)).cumsum(axis=0) * 1e-3
        at = np.concatenate([phase, rng.uniform(phase[0], phase[-1], 3000), [phase[0], phase[-1]]])
        oracle = _oracle_spline(phase, xs)
        for deriv, got in enumerate(_clamped_spline(phase, xs, at)):
            want = oracle(at, deriv)
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * np.abs(want).max())


def test_clamped_spline_read_at_its_own_knots_equals_scipy() -> None:
    """An iteration as long as planned samples the plan at its knots (up to the rounding of
    t / T): the shortcut that reads knots, slopes and curvatures off the pieces gives the same."""

    from controller.plans import _clamped_spline

    phase = np.linspace(0.0, 1.0, 1001)
    xs = np.random.default_rng(4).normal(size=(1001, 2)).cumsum(axis=0) * 1e-3
    at = np.arange(0.0, 1.0 + 0.5e-3, 1e-3) / 1.0  # the control grid of a 1 s iteration
    oracle = _oracle_spline(phase, xs)
    for deriv, got in enumerate(_clamped_spline(phase, xs, at)):
        want = oracle(at, deriv)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * np.abs(want).max())


def test_a_memo_keeps_its_capacity_and_survives_an_eviction_race() -> None:
    """controller.memo.remember: oldest out first; an entry another thread evicted is no error."""
    from controller.memo import remember

    memo: dict = {}
    for i in range(10):
        assert remember(memo, i, i * i, 4) == i * i
    assert list(memo) == [6, 7, 8, 9]
    memo.clear()
    remember(memo, "a", 1, 1)  # evicting from an empty memo
    assert memo == {"a": 1}


def test_a_plan_still_moving_at_its_end_is_not_bent_flat() -> None:
    """A reference that is still moving when the iteration ends by the clock (best's
    identification iteration on ilc §IV: a minimum-jerk prior of 1.5 s over a 1 s iteration) keeps
    its velocity to the last tick. Bent to zero slope in its last interval, it asked for ~270 m/s^2
    and the impedance law for ~2 kN in the last millisecond."""
    from controller.hman import simulate_iteration
    from controller.reproduce import ilc_scenario
    from controller.session import SessionRun

    session = SessionRun(ilc_scenario("case2", "best"))
    prep = session.prepare()
    assert prep.plan.phase == "identification"
    inp = prep.inputs
    x_plan = np.asarray(prep.plan.plan["x"])[:, 0]
    slope = (3 * x_plan[-1] - 4 * x_plan[-2] + x_plan[-3]) / (2e-3)  # the plan's own end velocity [m/s]
    assert slope > 0.2  # still moving
    assert abs(inp.v_r[-1, 0] - slope) < 1e-3 * slope
    assert float(np.abs(inp.a_r[-20:]).max()) < 10.0
    res = simulate_iteration(session.scenario.robot, inp, prep.x0)
    assert float(np.abs(res.command[-20:]).max()) < 100.0


def test_several_derivatives_share_one_transform_and_equal_each_alone() -> None:
    x = np.random.default_rng(3).normal(size=(5001, 2)).cumsum(axis=0)
    for window in (FFT_WINDOW - 1, FFT_WINDOW + 1, 201):
        together = savgol_derivatives(x, window, 3, (0, 1, 2), 1e-3)
        for deriv, got in enumerate(together):
            np.testing.assert_array_equal(got, savgol(x, window, 3, deriv, 1e-3))
