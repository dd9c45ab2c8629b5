"""Discrete DMP (dmp-trajectory-learning Eqs. (10)–(16), Remark 4), :mod:`controller.dmp`.

Oracles:
- invariants: a DMP reaches its goal whatever its weights (the forcing term dies with the phase);
  time scaling ``z(t; tau) = z(k t; k tau)``; the rollout is affine in the weights
  (``z = b + A xi``, :func:`rollout_matrix`);
- reproduction of a demonstration (a minimum-jerk reach and an irregular smooth one), with thresholds
  set from measurement (see each test);
- a second implementation: ``movement_primitives`` (a dev dependency) fitted to the same
  demonstration with the same gains and basis count.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from controller import dmp
from controller.errors import InputError, ShapeError, TimeGridError
from controller.minjerk import minimum_jerk

T = np.linspace(0.0, 1.0, 1001)  # 1 kHz over a 1 s demonstration


def _minjerk_demo() -> np.ndarray:
    return minimum_jerk(T, [0.05], [0.25], 1.0)


def _irregular_demo() -> np.ndarray:
    """A reach with two superposed wiggles, at rest at both ends (a DMP starts and ends at rest)."""
    base = minimum_jerk(T, [0.05], [0.25], 1.0)[:, 0]
    w = np.sin(np.pi * T) ** 2
    return (base + 0.02 * np.sin(3 * np.pi * T) * w + 0.008 * np.sin(7 * np.pi * T + 0.4) * w)[:, None]


def _demo_2d() -> np.ndarray:
    x = minimum_jerk(T, [0.07], [0.27], 1.0)[:, 0]
    y = 0.115 + 0.1 * (10 * T**3 - 15 * T**4 + 6 * T**5) + 0.05 * np.sin(np.pi * T) ** 3
    return np.stack([x, y], axis=1)


# -- goal, reproduction ---------------------------------------------------------------------------


def test_dmp_reaches_its_goal_whatever_its_weights() -> None:
    model = dmp.fit(T, _irregular_demo(), n_basis=20)
    long = np.linspace(0.0, 5.0, 5001)  # 5 tau: s = exp(-4.94 * 5) ~ 2e-11
    assert abs(dmp.rollout(model, long)[-1, 0] - 0.25) < 1e-6
    rng = np.random.default_rng(1)
    wild = model.with_weights(rng.normal(0.0, 200.0, size=model.weights.size))
    z = dmp.rollout(wild, long)
    assert np.abs(z - dmp.rollout(model, long)).max() > 0.01  # the weights did change the path
    assert abs(z[-1, 0] - 0.25) < 1e-3


def test_dmp_reproduces_a_minimum_jerk_demonstration() -> None:
    x = _minjerk_demo()
    model = dmp.fit(T, x)  # n_basis = 10
    err = np.abs(dmp.rollout(model, T) - x).max()
    # measured 1.2e-4 m with 10 basis functions (0.06 % of the 0.2 m reach); bound with a 2.5x margin
    assert err < 3e-4
    # more basis functions fit better (measured 6.9e-6 m with 30)
    assert np.abs(dmp.rollout(dmp.fit(T, x, n_basis=30), T) - x).max() < 3e-5


def test_dmp_reproduces_an_irregular_demonstration() -> None:
    x = _irregular_demo()
    err = np.abs(dmp.rollout(dmp.fit(T, x, n_basis=20), T) - x).max()
    # measured 6.9e-5 m with 20 basis functions (1.4e-3 m with 10: the wiggles need the basis);
    # bound 2e-4 m, twice the H-MAN's 0.1 mm position resolution
    assert err < 2e-4


def test_dmp_in_two_dimensions() -> None:
    x = _demo_2d()
    model = dmp.fit(T, x, n_basis=30)
    assert model.weights.shape == (2, 30) and model.n_dims == 2
    z = dmp.rollout(model, T)
    assert z.shape == (1001, 2)
    # measured 6.9e-6 m and 9.3e-6 m per axis
    assert np.abs(z - x).max() < 5e-5
    np.testing.assert_allclose(model.z0, x[0], atol=1e-15)
    np.testing.assert_allclose(model.goal, x[-1], atol=1e-15)
    # each axis is its own transformation system: fitting an axis alone gives the same weights
    alone = dmp.fit(T, x[:, 1:], n_basis=30)
    np.testing.assert_allclose(alone.weights[0], model.weights[1], rtol=1e-10, atol=1e-10)


def test_several_demonstrations_of_different_speeds_are_time_normalised() -> None:
    x = _irregular_demo()
    slow_t = 1.25 * T
    model = dmp.fit([T, slow_t], [x, x], n_basis=20)
    assert model.tau == pytest.approx(1.125)  # the mean duration
    # the same shape at two speeds: the fit is the shape, played over tau
    z = dmp.rollout(model, model.tau * T)
    assert np.abs(z - x).max() < 2e-4


# -- structure ------------------------------------------------------------------------------------


def test_temporal_scaling() -> None:
    model = dmp.fit(T, _irregular_demo(), n_basis=20)
    z, zd, zdd = dmp.rollout_states(model, T)
    z2, zd2, zdd2 = dmp.rollout_states(model, 2 * T, tau=2 * model.tau)
    # z2(2t) = z(t), so z2' = z'/2 and z2'' = z''/4
    np.testing.assert_allclose(z2, z, rtol=0, atol=1e-12)
    np.testing.assert_allclose(2 * zd2, zd, rtol=0, atol=1e-12)
    np.testing.assert_allclose(4 * zdd2, zdd, rtol=0, atol=1e-10)
    # and the slow one really is slower on the clock
    assert np.abs(dmp.rollout(model, T, tau=2 * model.tau) - z).max() > 0.05


@pytest.mark.parametrize("demo", [_irregular_demo, _demo_2d])
def test_rollout_is_affine_in_the_weights(demo) -> None:
    model = dmp.fit(T, demo(), n_basis=15)
    (A, b), (Av, bv) = dmp.rollout_matrix(model, T)
    assert A.shape == (1001, 15, model.n_dims) and b.shape == (1001, model.n_dims)
    rng = np.random.default_rng(2)
    for w in (model.weights, rng.normal(0.0, 50.0, size=model.weights.shape)):
        m = model.with_weights(w.ravel())
        z, zd, _ = dmp.rollout_states(m, T)
        for d in range(model.n_dims):
            np.testing.assert_allclose(b[:, d] + A[:, :, d] @ w[d], z[:, d], rtol=0, atol=1e-10)
            np.testing.assert_allclose(bv[:, d] + Av[:, :, d] @ w[d], zd[:, d], rtol=0, atol=1e-9)


def test_weights_flat_and_with_weights_round_trip() -> None:
    model = dmp.fit(T, _demo_2d(), n_basis=12)
    flat = model.weights_flat
    assert flat.shape == (24,)
    np.testing.assert_array_equal(flat[:12], model.weights[0])  # dimension-major
    np.testing.assert_array_equal(model.with_weights(flat).weights, model.weights)
    flat[0] += 1.0  # a copy: changing it leaves the model alone
    assert model.weights[0, 0] != flat[0]
    other = model.with_weights(flat)
    assert other.weights[0, 0] == flat[0] and model.weights[0, 0] == flat[0] - 1.0
    with pytest.raises(ShapeError, match=r"^weights:"):
        model.with_weights(np.zeros(23))
    with pytest.raises(InputError, match=r"^weights:"):
        model.with_weights(np.full(24, np.nan))
    # and the model survives JSON exactly
    back = dmp.DMPModel.from_dict(json.loads(json.dumps(model.to_dict())))
    np.testing.assert_array_equal(dmp.rollout(back, T), dmp.rollout(model, T))


def test_rollout_on_a_non_uniform_grid_matches_the_uniform_one() -> None:
    model = dmp.fit(T, _irregular_demo(), n_basis=20)
    z = dmp.rollout(model, T)
    rng = np.random.default_rng(3)
    # samples of the uniform grid, unevenly spaced
    idx = np.unique(np.concatenate([[0, 1000], rng.choice(np.arange(1, 1000), 300, replace=False)]))
    np.testing.assert_allclose(dmp.rollout(model, T[idx]), z[idx], rtol=0, atol=1e-12)
    # the time origin is the first sample
    np.testing.assert_allclose(dmp.rollout(model, T + 5.0), z, rtol=0, atol=1e-12)


@pytest.mark.parametrize("t_end", [1.0, 0.5004])
def test_rollout_at_arbitrary_times_is_within_interpolation_error(t_end: float) -> None:
    """Gaps of 1-4 ms, the last sample mid-movement (0.5004 s) or at rest (1 s).

    The rollout runs on a 1 ms grid and interpolates linearly, so every sample — the last one
    included — is within the 1 ms grid's own FOH error (measured against the exact trajectory) plus
    the interpolation error h^2/8 max|z''| of it; a 100 kHz rollout stands for the exact trajectory
    (it agrees with a 200 kHz one to 2e-10 m).
    """
    model = dmp.fit(T, _irregular_demo(), n_basis=20)
    rng = np.random.default_rng(4)
    tn = np.concatenate([[0.0], np.cumsum(rng.uniform(1e-3, 4e-3, 400))])
    tn = np.append(tn[tn < t_end - 1e-3], t_end)
    fine = np.linspace(0.0, 1.0, 100001)
    z_fine, _, zdd_fine = dmp.rollout_states(model, fine)
    exact = np.interp(tn, fine, z_fine[:, 0])
    foh_1ms = np.abs(dmp.rollout(model, T)[:, 0] - z_fine[::100, 0]).max()  # ~5e-7 m
    bound = foh_1ms + 1e-3**2 / 8 * np.abs(zdd_fine).max()  # + ~8e-7 m
    err = np.abs(dmp.rollout(model, tn)[:, 0] - exact)
    assert err[:-1].max() < 1.5 * bound
    assert err[-1] < 1.5 * bound, f"last sample off by {err[-1]:.3g} m"


# -- against movement_primitives --------------------------------------------------------------------


@pytest.mark.parametrize(("demo", "n_basis"), [(_minjerk_demo, 10), (_irregular_demo, 20)])
def test_against_movement_primitives(demo, n_basis: int) -> None:
    from movement_primitives.dmp import DMP  # dev dependency: a missing package fails, not skips

    x = demo()
    theirs = DMP(n_dims=1, execution_time=1.0, dt=0.001, n_weights_per_dim=n_basis)  # alpha 25, beta 6.25
    theirs.imitate(T, x)
    _, y = theirs.open_loop()
    err_theirs = np.abs(y[: T.shape[0]] - x).max()
    err_ours = np.abs(dmp.rollout(dmp.fit(T, x, n_basis=n_basis, alpha=25.0, beta=6.25), T) - x).max()
    # measured: minimum jerk 1.2e-4 (ours) vs 3.8e-4 m (theirs); irregular 6.9e-5 vs 6.4e-4 m
    assert err_theirs < 1e-3, "movement_primitives should reproduce the demonstration too"
    assert err_ours <= 1.5 * err_theirs


# -- bad inputs -----------------------------------------------------------------------------------


def test_bad_fits_name_their_field() -> None:
    x = _minjerk_demo()
    t_back = T.copy()
    t_back[500] = t_back[499]
    with pytest.raises(TimeGridError, match=r"^t_s\[0\]:"):
        dmp.fit(t_back, x)
    x_nan = x.copy()
    x_nan[3] = np.nan
    with pytest.raises(InputError, match=r"^demos\[0\]:"):
        dmp.fit(T, x_nan)
    with pytest.raises(ShapeError, match=r"^demos\[0\]:"):
        dmp.fit(T, x[:-1])
    with pytest.raises(ShapeError, match=r"^demos\[1\]:"):
        dmp.fit([T, T], [x, _demo_2d()])
    with pytest.raises(InputError, match=r"^n_basis:"):
        dmp.fit(T, x, n_basis=1)
    with pytest.raises(InputError, match=r"^tau:"):
        dmp.fit(T, x, tau=-1.0)
    with pytest.raises(InputError, match=r"^alpha:"):
        dmp.fit(T, x, alpha=float("nan"))
    model = dmp.fit(T, x)
    with pytest.raises(InputError, match=r"^t_s:"):
        dmp.rollout_matrix(model, T**2)  # non-uniform
    with pytest.raises(TimeGridError, match=r"^t_s:"):
        dmp.rollout(model, T[::-1])
