"""Minimum-jerk point-to-point model (ilc-prescribed-force, Eq. (39)).

``x_h(t, eta) = (x0 - xf) (15 tau^4 - 6 tau^5 - 10 tau^3) + x0`` with ``tau = t / eta``.

The polynomial is only a model of the movement on ``0 <= tau <= 1``: past the movement's end
the hand rests at ``xf`` (and before its start at ``x0``), so ``tau`` is clipped to [0, 1].
Evaluating the raw polynomial beyond ``tau = 1`` would send the hand far past its goal.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.errors import InputError

__all__ = ["minimum_jerk", "minimum_jerk_position", "minimum_jerk_derivatives", "minimum_jerk_duration_gradient"]


def _check(
    t_in: ArrayLike, start: ArrayLike, goal: ArrayLike, duration: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    t = np.asarray(t_in, dtype=float)
    x0 = np.atleast_1d(np.asarray(start, dtype=float))
    xf = np.atleast_1d(np.asarray(goal, dtype=float))
    if x0.shape != xf.shape or x0.ndim != 1:
        raise InputError("goal", f"start and goal must be vectors of one shape, got {x0.shape} and {xf.shape}")
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(xf))):
        raise InputError("start", "start and goal must be finite")
    if not np.isfinite(duration) or duration <= 0:
        raise InputError("duration", f"must be a positive number of seconds, got {duration!r}")
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise InputError("t", "must be a finite 1-D array of times [s]")
    return t, x0, xf


def minimum_jerk(t: ArrayLike, start: ArrayLike, goal: ArrayLike, duration: float) -> NDArray[np.float64]:
    """Position of a minimum-jerk reach (Eq. (39)).

    Parameters
    ----------
    t : array, shape (n_steps,) [s]
    start, goal : array, shape (n_dims,) [m]
    duration : float [s] — the characteristic parameter ``eta``.

    Returns
    -------
    x : ndarray, shape (n_steps, n_dims) [m]
    """
    t, x0, xf = _check(t, start, goal, duration)
    return minimum_jerk_position(t, x0, xf, duration)


def minimum_jerk_position(t: NDArray[np.float64], x0: NDArray[np.float64], xf: NDArray[np.float64],
                          duration: float) -> NDArray[np.float64]:
    """:func:`minimum_jerk` without its input checks, for a caller whose inputs are known valid:
    ``t`` (n_steps,) and ``x0``, ``xf`` (n_dims,) float arrays, ``duration > 0`` (``best`` plans on
    its own grid with a bounded duration; on 1000 samples the checks cost more than the polynomial)."""
    tau = np.clip(t / duration, 0.0, 1.0)
    # x = (x0 - xf)(15 tau^4 - 6 tau^5 - 10 tau^3) + x0 = x0 + (xf - x0) tau^3 (10 - 15 tau + 6 tau^2)
    shape = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    return x0 + shape[:, None] * (xf - x0)


def minimum_jerk_derivatives(
    t: ArrayLike, start: ArrayLike, goal: ArrayLike, duration: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Position [m], velocity [m/s] and acceleration [m/s^2], each shape (n_steps, n_dims).

    Velocity and acceleration are zero outside the movement (clipped ``tau``).
    """
    t, x0, xf = _check(t, start, goal, duration)
    tau_raw = t / duration
    inside = ((tau_raw > 0) & (tau_raw < 1))[:, None]
    tau = np.clip(tau_raw, 0.0, 1.0)
    tau2 = tau * tau
    d = xf - x0
    # 10 tau^3 - 15 tau^4 + 6 tau^5, its derivative 30 tau^2 (1 - tau)^2 and 60 tau (1 - tau)(1 - 2 tau)
    x = x0 + (tau2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)))[:, None] * d
    v = (tau2 * (30.0 + tau * (-60.0 + 30.0 * tau)) / duration * inside[:, 0])[:, None] * d
    a = (tau * (60.0 + tau * (-180.0 + 120.0 * tau)) / duration**2 * inside[:, 0])[:, None] * d
    return x, v, a


def minimum_jerk_duration_gradient(
    t: ArrayLike, start: ArrayLike, goal: ArrayLike, duration: float
) -> NDArray[np.float64]:
    """d x / d duration [m/s], shape (n_steps, n_dims): ``-v(t) * t / duration``."""
    t_arr = np.asarray(t, dtype=float)
    _, v, _ = minimum_jerk_derivatives(t_arr, start, goal, duration)
    # x(t/eta): dx/deta = x'(tau) * (-t/eta^2) = -v t / eta
    return -v * (t_arr / duration)[:, None]
