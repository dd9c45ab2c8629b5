"""Recursive least squares with a forgetting factor and polynomial regressors.

ilc-prescribed-force Eqs. (24)–(26), (40), (42); dmp-trajectory-learning Eqs. (24)–(29).

=========  ===========================================  ===========================
symbol     meaning                                      here
=========  ===========================================  ===========================
phi, chi   regressor vector                             ``phi`` (m,)
theta      coefficients (sigma in ilc Eq. (24))         ``RLSState.theta`` (m,)
P          inverse weighted covariance (kappa / sigma)  ``RLSState.P`` (m, m)
lam        forgetting factor (epsilon / varsigma)       ``forgetting``
=========  ===========================================  ===========================

The update is the standard exponentially weighted RLS; the gain is ``P_{j-1} phi / (lam + phi^T
P_{j-1} phi)`` as in the Appendix's Eq. (49). (Eq. (26) as printed divides ``kappa_j chi`` by
``eps + chi^T kappa_j chi`` once more; that is not least squares, and the Appendix's proof uses
the standard form, so the standard form is implemented.) With ``lam = 1`` it minimises the
summed squared residuals plus the prior term — the batch least-squares solution (tested).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from controller.errors import InputError, NumericalError, ShapeError

__all__ = ["RLSState", "rls_init", "rls_update", "poly_features", "poly_gradient", "quadratic_features"]


class RLSState(NamedTuple):
    """RLS estimate: ``theta`` (m,) and ``P`` (m, m)."""

    theta: NDArray[np.float64]
    P: NDArray[np.float64]


def rls_init(n_features: int, *, p0: float = 1e4, theta0: NDArray[np.float64] | None = None) -> RLSState:
    """Initial state ``theta = theta0 or 0``, ``P = p0 I`` (positive definite, Eq. (25))."""
    if n_features < 1:
        raise InputError("n_features", "must be >= 1")
    if not p0 > 0:
        raise InputError("p0", "must be > 0")
    theta = np.zeros(n_features) if theta0 is None else np.asarray(theta0, dtype=float).copy()
    if theta.shape != (n_features,):
        raise ShapeError("theta0", f"must have shape ({n_features},)")
    return RLSState(theta, p0 * np.eye(n_features))


def rls_update(state: RLSState, phi: NDArray[np.float64], y: float, forgetting: float = 1.0) -> RLSState:
    """One RLS step with forgetting factor ``forgetting`` in (0, 1]. Returns a new state."""
    phi = np.asarray(phi, dtype=float)
    if phi.shape != state.theta.shape:
        raise ShapeError("phi", f"must have shape {state.theta.shape}, got {phi.shape}")
    if not 0.0 < forgetting <= 1.0:
        raise InputError("forgetting", f"must be in (0, 1], got {forgetting}")
    if not (np.all(np.isfinite(phi)) and np.isfinite(y)):
        raise InputError("phi", "regressor and observation must be finite")
    P = state.P
    Pphi = P @ phi
    denom = forgetting + phi @ Pphi  # lam + phi^T P_{j-1} phi
    gain = Pphi / denom  # K = P_{j-1} phi / (lam + phi^T P_{j-1} phi)
    theta = state.theta + gain * (y - phi @ state.theta)  # theta_j = theta_{j-1} + K (y - phi^T theta_{j-1})
    P_new = (P - np.outer(gain, Pphi)) / forgetting  # P_j = (P_{j-1} - K phi^T P_{j-1}) / lam
    P_new = 0.5 * (P_new + P_new.T)
    if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(P_new))):
        raise NumericalError("rls", "the covariance or the estimate became non-finite")
    return RLSState(theta, P_new)


def poly_features(xi: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    """Separable powers ``[1, xi, xi∘xi, ..., xi^order]`` (dmp Eq. (25)), shape (N*order + 1,).

    With ``N = 1`` and ``order = 2`` this is ilc-prescribed-force's ``[1, eta, eta^2]`` (Eq. (40)).
    """
    xi = np.atleast_1d(np.asarray(xi, dtype=float))
    if order < 1:
        raise InputError("order", "must be >= 1")
    return np.concatenate([[1.0], *[xi**k for k in range(1, order + 1)]])


def quadratic_features(eta: float) -> NDArray[np.float64]:
    """``chi(eta) = [1, eta, eta^2]`` (ilc-prescribed-force Eq. (40))."""
    return poly_features(np.array([eta]), 2)


def poly_gradient(theta: NDArray[np.float64], xi: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    """Gradient of ``phi(xi)^T theta`` w.r.t. ``xi`` (dmp Eq. (29); ilc Eq. (42)), shape (N,).

    ``d/dxi_i = sum_k k theta_{k,i} xi_i^(k-1)`` with ``theta = [theta_0, theta_1^1..N, ..., theta_m^1..N]``.
    """
    xi = np.atleast_1d(np.asarray(xi, dtype=float))
    n = xi.shape[0]
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (n * order + 1,):
        raise ShapeError("theta", f"must have shape ({n * order + 1},)")
    grad = np.zeros(n)
    for k in range(1, order + 1):
        grad += k * theta[1 + (k - 1) * n : 1 + k * n] * xi ** (k - 1)
    return grad
