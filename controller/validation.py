"""Input checks shared by the core and the server: arrays, time grids, trajectories."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.errors import InputError, ShapeError, TimeGridError

__all__ = ["as_time", "as_positions", "check_trajectory", "number", "MIN_TRAJECTORY_S", "MIN_SAMPLES"]

MIN_TRAJECTORY_S = 0.2
MIN_SAMPLES = 20


def number(value: Any, field: str, *, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False) -> float:
    """A finite float within [lo, hi] (or (lo, hi] with ``lo_open``), else an error naming ``field``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(field, f"must be a number, got {value!r}")
    v = float(value)
    if not np.isfinite(v):
        raise InputError(field, "must be finite (not NaN or inf)")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise InputError(field, f"must be {'>' if lo_open else '>='} {lo}, got {v}")
    if hi is not None and v > hi:
        raise InputError(field, f"must be <= {hi}, got {v}")
    return v


def as_time(t: Any, field: str = "t_s", *, min_samples: int = 2) -> NDArray[np.float64]:
    """A finite, strictly increasing 1-D time vector [s]."""
    try:
        arr = np.asarray(t, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(field, f"must be an array of numbers ({exc})") from None
    if arr.ndim != 1:
        raise ShapeError(field, f"must be 1-D, got shape {arr.shape}")
    if arr.shape[0] < min_samples:
        raise TimeGridError(field, f"needs at least {min_samples} samples, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise TimeGridError(field, "contains NaN or inf")
    if np.any(np.diff(arr) <= 0):
        k = int(np.argmax(np.diff(arr) <= 0))
        raise TimeGridError(field, f"must be strictly increasing (sample {k + 1} is not after sample {k})")
    return arr


def as_positions(x: Any, n_steps: int, field: str = "x_m", dims: int | None = None) -> NDArray[np.float64]:
    """Positions as (n_steps, n_dims); a 1-D array is one dimension."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(field, f"must be an array of numbers ({exc})") from None
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ShapeError(field, f"must be (n_steps, n_dims), got shape {arr.shape}")
    if arr.shape[0] != n_steps:
        raise ShapeError(field, f"has {arr.shape[0]} samples but the time vector has {n_steps}")
    if dims is not None and arr.shape[1] != dims:
        raise ShapeError(field, f"must have {dims} dimension(s), got {arr.shape[1]}")
    if arr.shape[1] not in (1, 2):
        raise ShapeError(field, f"must have 1 or 2 dimensions, got {arr.shape[1]}")
    if not np.all(np.isfinite(arr)):
        raise InputError(field, "contains NaN or inf")
    return arr


def check_trajectory(t_s: Any, x_m: Any, *, field: str = "demonstration", dims: int | None = None,
                     min_duration_s: float = MIN_TRAJECTORY_S) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Validate a recorded or uploaded trajectory on the H-MAN plate.

    Returns ``(t, x)`` with ``t`` shape (n_steps,) [s] and ``x`` shape (n_steps, n_dims) [m].
    Raises an error naming ``field.t_s`` or ``field.x_m``: NaN/inf, time not strictly increasing,
    too short (fewer than 20 samples or under 0.2 s), outside the workspace, wrong dimension.
    """
    from controller.hman import in_workspace  # local: hman imports this module's neighbours

    t = as_time(t_s, f"{field}.t_s", min_samples=MIN_SAMPLES)
    if t[-1] - t[0] < min_duration_s:
        raise TimeGridError(f"{field}.t_s", f"lasts {t[-1] - t[0]:.3f} s; at least {min_duration_s} s is needed")
    x = as_positions(x_m, t.shape[0], f"{field}.x_m", dims)
    inside = in_workspace(x)
    if not inside.all():
        k = int(np.argmax(~inside))
        raise InputError(f"{field}.x_m", f"sample {k} {x[k].tolist()} lies outside the 342 x 330 mm workspace")
    return t, x
