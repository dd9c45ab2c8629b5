"""Recursive least squares (ilc-prescribed-force Eqs. (24)–(26); dmp-trajectory-learning Eqs. (24)–(29)).

Oracles:
- RLS from ``theta_0 = 0, P_0 = p0 I`` with forgetting ``lam`` minimises, after n samples,
  ``sum_i lam^(n-i) (y_i - phi_i^T theta)^2 + lam^n |theta|^2 / p0`` — a batch (weighted, ridge)
  least-squares problem solved here with ``numpy.linalg.lstsq``; with ``lam = 1`` and a large
  ``p0`` it is the ordinary least-squares solution;
- the polynomial model's gradient (Eqs. (29), (42)) against central finite differences of
  ``phi(xi)^T theta``.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.errors import InputError, NumericalError, ShapeError
from controller.rls import RLSState, poly_features, poly_gradient, quadratic_features, rls_init, rls_update


def _run(phi: np.ndarray, y: np.ndarray, lam: float, p0: float) -> RLSState:
    state = rls_init(phi.shape[1], p0=p0)
    for row, yi in zip(phi, y, strict=True):
        state = rls_update(state, row, float(yi), lam)
    return state


def _weighted_ridge(phi: np.ndarray, y: np.ndarray, lam: float, p0: float) -> np.ndarray:
    n, m = phi.shape
    w = np.sqrt(lam ** np.arange(n - 1, -1, -1))  # lam^(n-i)
    A = np.vstack([phi * w[:, None], np.sqrt(lam**n / p0) * np.eye(m)])
    b = np.concatenate([y * w, np.zeros(m)])
    return np.linalg.lstsq(A, b, rcond=None)[0]


@pytest.fixture
def data() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(20240611)
    phi = rng.normal(size=(200, 5))
    theta_true = rng.normal(size=5)
    y = phi @ theta_true + rng.normal(scale=0.1, size=200)
    return phi, y, theta_true


def test_rls_with_forgetting_one_equals_batch_least_squares(data) -> None:
    phi, y, _ = data
    state = _run(phi, y, 1.0, p0=1e8)
    ols = np.linalg.lstsq(phi, y, rcond=None)[0]
    # the prior term |theta|^2/p0 moves the solution by ~|theta| / (p0 * sigma_min(phi)^2) ~ 1e-10
    np.testing.assert_allclose(state.theta, ols, rtol=0, atol=1e-8)
    # and exactly the ridge-regularised problem RLS solves
    np.testing.assert_allclose(state.theta, _weighted_ridge(phi, y, 1.0, 1e8), rtol=0, atol=1e-10)
    # P is the inverse of the information matrix phi^T phi + I/p0 (the first updates, from P_0 = 1e8 I,
    # cancel ~8 digits, so P agrees to ~1e-8 of its size)
    P_ref = np.linalg.inv(phi.T @ phi + np.eye(5) / 1e8)
    np.testing.assert_allclose(state.P, P_ref, rtol=0, atol=1e-8 * np.abs(P_ref).max())


def test_rls_with_forgetting_equals_exponentially_weighted_least_squares(data) -> None:
    phi, y, _ = data
    phi, y = phi[:60], y[:60]
    for lam in (0.97, 0.8):
        state = _run(phi, y, lam, p0=1e4)
        np.testing.assert_allclose(state.theta, _weighted_ridge(phi, y, lam, 1e4), rtol=0, atol=1e-8)
    # and forgetting really changes the answer (the test would not notice a lam that is ignored)
    assert np.linalg.norm(_run(phi, y, 0.8, 1e4).theta - _run(phi, y, 1.0, 1e4).theta) > 1e-3


def test_forgetting_tracks_a_change_that_plain_least_squares_averages_away() -> None:
    rng = np.random.default_rng(7)
    phi = rng.normal(size=(120, 2))
    y = np.where(np.arange(120) < 60, phi @ [1.0, -1.0], phi @ [3.0, 2.0])
    # the first 60 samples keep a weight 0.8^60 ~ 1.5e-6 against ~1/(1 - 0.8) = 5 for the last ones
    np.testing.assert_allclose(_run(phi, y, 0.8, 1e6).theta, [3.0, 2.0], atol=1e-4)
    assert np.linalg.norm(_run(phi, y, 1.0, 1e6).theta - [3.0, 2.0]) > 0.5


def test_update_returns_a_new_state_and_leaves_its_arguments_alone(data) -> None:
    phi, y, _ = data
    state = _run(phi[:10], y[:10], 1.0, 1e4)
    theta0, P0, row = state.theta.copy(), state.P.copy(), phi[10].copy()
    new = rls_update(state, row, float(y[10]), 0.9)
    np.testing.assert_array_equal(state.theta, theta0)
    np.testing.assert_array_equal(state.P, P0)
    np.testing.assert_array_equal(row, phi[10])
    assert not np.array_equal(new.theta, theta0)


@pytest.mark.parametrize(
    ("phi", "y", "field"),
    [
        ([np.nan, 1.0, 2.0], 1.0, "phi"),
        ([0.0, np.inf, 2.0], 1.0, "phi"),
        ([0.0, 1.0, 2.0], float("nan"), "phi"),
    ],
)
def test_non_finite_input_raises(phi, y, field) -> None:
    with pytest.raises(InputError, match=rf"^{field}:"):
        rls_update(rls_init(3), np.array(phi), y)


def test_bad_shapes_and_forgetting_raise() -> None:
    with pytest.raises(ShapeError, match=r"^phi:"):
        rls_update(rls_init(3), np.ones(4), 1.0)
    with pytest.raises(InputError, match=r"^forgetting:"):
        rls_update(rls_init(3), np.ones(3), 1.0, forgetting=0.0)
    with pytest.raises(InputError, match=r"^forgetting:"):
        rls_update(rls_init(3), np.ones(3), 1.0, forgetting=1.5)
    with pytest.raises(InputError, match=r"^p0:"):
        rls_init(3, p0=0.0)
    with pytest.raises(ShapeError, match=r"^theta0:"):
        rls_init(3, theta0=np.zeros(2))


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_a_covariance_that_blows_up_raises_instead_of_going_silently_non_finite() -> None:
    # no excitation and a tiny forgetting factor: P grows 1000x per step and overflows in ~100 steps
    state = rls_init(2)
    with pytest.raises(NumericalError, match=r"^rls:"):
        for _ in range(400):
            state = rls_update(state, np.zeros(2), 0.0, forgetting=1e-3)


def test_poly_features_layout() -> None:
    xi = np.array([2.0, -3.0])
    np.testing.assert_array_equal(poly_features(xi, 3), [1.0, 2.0, -3.0, 4.0, 9.0, 8.0, -27.0])
    np.testing.assert_array_equal(quadratic_features(1.5), [1.0, 1.5, 2.25])  # ilc Eq. (40)


@pytest.mark.parametrize(("n", "order"), [(1, 2), (3, 3), (10, 2)])
def test_poly_gradient_matches_finite_differences(n: int, order: int) -> None:
    rng = np.random.default_rng(n * 10 + order)
    theta = rng.normal(size=n * order + 1)
    xi = rng.uniform(-2, 2, size=n)
    grad = poly_gradient(theta, xi, order)
    h = 1e-6
    fd = np.array(
        [
            (poly_features(xi + h * e, order) @ theta - poly_features(xi - h * e, order) @ theta) / (2 * h)
            for e in np.eye(n)
        ]
    )
    np.testing.assert_allclose(grad, fd, rtol=1e-7, atol=1e-7)


def test_poly_gradient_of_the_ilc_quadratic_is_sigma1_plus_2_sigma2_eta() -> None:
    sigma = np.array([0.3, -2.0, 1.5])
    np.testing.assert_allclose(poly_gradient(sigma, np.array([0.8]), 2), [-2.0 + 2 * 1.5 * 0.8], rtol=1e-15)
    with pytest.raises(ShapeError, match=r"^theta:"):
        poly_gradient(np.zeros(4), np.array([0.8]), 2)
