"""The papers' Adam variant: a moment vector, a *scalar* second moment, bias correction.

ilc-prescribed-force Eqs. (28)–(32) (dmp-trajectory-learning Eqs. (30)–(34) with its symbols
``kappa_eps, kappa_lambda, kappa_xi, eta``):

    omega_j = p_w omega_{j-1} + (1 - p_w) grad                 (28)
    rho_j   = p_r rho_{j-1}   + (1 - p_r) grad^T grad          (29)
    omega^_j = omega_j / (1 - p_w^j)                           (30)
    rho^_j   = rho_j / (1 - p_r^j)                             (31)
    eta_{j+1} = eta_j - lr / sqrt(rho^_j + gamma) * omega^_j   (32)

dmp-trajectory-learning prints the bias correction as ``/(1 - kappa)`` without the power ``j``;
that is Kingma & Ba's correction with its exponent lost, and the power is used here.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from controller.errors import InputError, NumericalError, ShapeError

__all__ = ["AdamState", "AdamConfig", "adam_init", "adam_step"]


class AdamConfig(NamedTuple):
    lr: float = 0.2  # upsilon / kappa_xi
    p_omega: float = 0.3  # first-moment decay
    p_rho: float = 0.3  # second-moment decay
    gamma: float = 0.1  # singularity guard


class AdamState(NamedTuple):
    """``j`` steps taken, moment vector ``omega`` (n,), scalar second moment ``rho``."""

    j: int
    omega: NDArray[np.float64]
    rho: float


def adam_init(n: int) -> AdamState:
    return AdamState(0, np.zeros(n), 0.0)


def _check(cfg: AdamConfig) -> None:
    for name in ("p_omega", "p_rho"):
        v = getattr(cfg, name)
        if not 0.0 <= v < 1.0:
            raise InputError(f"adam.{name}", f"a decay rate must be in [0, 1), got {v}")
    if not cfg.gamma > 0:
        raise InputError("adam.gamma", "must be > 0")
    if not cfg.lr > 0:
        raise InputError("adam.lr", "must be > 0")


def adam_step(
    state: AdamState, params: NDArray[np.float64], grad: NDArray[np.float64], cfg: AdamConfig
) -> tuple[NDArray[np.float64], AdamState]:
    """One step; returns ``(new_params, new_state)`` without changing its arguments."""
    _check(cfg)
    params = np.asarray(params, dtype=float)
    grad = np.asarray(grad, dtype=float)
    if grad.shape != params.shape or grad.shape != state.omega.shape:
        raise ShapeError("grad", f"must have shape {params.shape}")
    if not np.all(np.isfinite(grad)):
        raise NumericalError("grad", "the estimated gradient is not finite")
    j = state.j + 1
    omega = cfg.p_omega * state.omega + (1 - cfg.p_omega) * grad  # (28)
    rho = cfg.p_rho * state.rho + (1 - cfg.p_rho) * float(grad @ grad)  # (29)
    omega_hat = omega / (1 - cfg.p_omega**j)  # (30)
    rho_hat = rho / (1 - cfg.p_rho**j)  # (31)
    new = params - cfg.lr / np.sqrt(rho_hat + cfg.gamma) * omega_hat  # (32)
    return new, AdamState(j, omega, rho)
