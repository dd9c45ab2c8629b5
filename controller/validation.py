"""Input checks shared by the core and the server: arrays, time grids, trajectories."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.errors import InputError, ShapeError, TimeGridError

__all__ = ["as_time", "as_positions", "check_trajectory", "check_demonstration", "demonstration_consistency", "number",
           "MIN_TRAJECTORY_S", "MIN_SAMPLES"]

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


#: one demonstrated movement lasts at most this long [s] (a longer one is not one movement: times in ms?)
MAX_DEMONSTRATION_S = 60.0
#: a start or goal this far from the others' (median) is marked [m], unless they scatter more
DEMONSTRATION_POSITION_TOL_M = 0.01
#: a duration this many times longer or shorter than the others' (median) is marked
DEMONSTRATION_DURATION_RATIO = 1.3


def check_demonstration(t: NDArray[np.float64], x: NDArray[np.float64], *, field: str = "demonstration",
                        max_speed_m_s: float | None = None) -> None:
    """Reject a trajectory no arm on the H-MAN can have made (after :func:`check_trajectory`).

    ``t`` (n,) [s], ``x`` (n, dims) [m]. Raises an error naming ``{field}.t_s`` when it lasts
    longer than :data:`MAX_DEMONSTRATION_S` (one movement, not a minute of them), or
    ``{field}.x_m`` when it moves faster than the handle may (``max_speed_m_s``, by default the
    safety supervisor's ``RobotParams.max_speed_m_s``), the speed read over 20 ms steps (or the
    sampling interval, if coarser) so that one sample's jitter is not taken for a speed.
    """
    if max_speed_m_s is None:
        from controller.hman import RobotParams  # local, as in check_trajectory

        max_speed_m_s = RobotParams().max_speed_m_s
    duration = float(t[-1] - t[0])
    if duration > MAX_DEMONSTRATION_S:
        raise TimeGridError(f"{field}.t_s", f"lasts {duration:.1f} s; one movement lasts at most "
                            f"{MAX_DEMONSTRATION_S:.0f} s (are the times in milliseconds?)")
    h = max(0.02, float(np.median(np.diff(t))))
    grid = np.append(np.arange(t[0], t[-1], h), t[-1])
    xs = np.stack([np.interp(grid, t, x[:, d]) for d in range(x.shape[1])], axis=1)
    dt = np.diff(grid)
    ok = dt > 1e-9
    speed = np.linalg.norm(np.diff(xs, axis=0)[ok], axis=1) / dt[ok]
    if speed.size and float(speed.max()) > max_speed_m_s:
        k = int(np.argmax(speed))
        raise InputError(f"{field}.x_m", f"moves at {speed[k]:.2f} m/s near t = {grid[:-1][ok][k] - t[0]:.2f} s; "
                         f"the handle moves at most {max_speed_m_s:g} m/s")


def demonstration_consistency(t: NDArray[np.float64], x: NDArray[np.float64], others: list | tuple, *,
                              reference: tuple | None = None) -> list[dict[str, Any]]:
    """Where a demonstration disagrees markedly with the patient's others: its start, goal, duration.

    Parameters
    ----------
    t, x : the demonstration, (n,) [s] and (n, dims) [m].
    others : the patient's other demonstrations, ``[(t (m,), x (m, dims)), ...]``.
    reference : ``(start (dims,) [m], goal (dims,) [m], duration [s])`` to compare with when there
        are no others (the patient's profile), or None.

    Returns
    -------
    ``[{field, message, value, reference}, ...]`` for ``start_m``, ``goal_m`` (more than
    :data:`DEMONSTRATION_POSITION_TOL_M` from the others' median, or three times their own median
    scatter if that is larger) and ``duration_s`` (more than :data:`DEMONSTRATION_DURATION_RATIO`
    times longer or shorter than their median, or twice their median scatter in log-ratio); empty when
    it agrees. Advisory: a learner built on demonstrations averages them, and one that starts
    elsewhere or at another tempo pulls the average away from how this patient moves.
    """
    start, goal, duration = x[0], x[-1], float(t[-1] - t[0])
    if others:
        starts = np.stack([np.asarray(o[1], dtype=float)[0] for o in others])
        goals = np.stack([np.asarray(o[1], dtype=float)[-1] for o in others])
        durations = np.array([float(o[0][-1] - o[0][0]) for o in others])
        n = len(others)
        many = n > 1
        what = f"the patient's {n} other demonstrations" if many else "the patient's other demonstration"
        median = ", median" if many else ""
        places = {"start_m": f"where {what} start{'' if many else 's'}", "goal_m": f"where {what} end{'' if many else 's'}"}
        lasting = what
    elif reference is not None:
        starts = np.atleast_2d(np.asarray(reference[0], dtype=float))
        goals = np.atleast_2d(np.asarray(reference[1], dtype=float))
        durations = np.array([float(reference[2])])
        median = ""
        places = {"start_m": "the start in the patient's profile", "goal_m": "the goal in the patient's profile"}
        lasting = "the movement in the patient's profile"
    else:
        return []
    out: list[dict[str, Any]] = []
    for name, here, there in (("start_m", start, starts), ("goal_m", goal, goals)):
        med = np.median(there, axis=0)
        scatter = float(np.median(np.linalg.norm(there - med, axis=1)))
        tol = max(DEMONSTRATION_POSITION_TOL_M, 3.0 * scatter)
        off = float(np.linalg.norm(here - med))
        if off > tol:
            where = ", ".join(f"{v * 1000:.0f}" for v in med)
            out.append({"field": name, "value": here.tolist(), "reference": med.tolist(),
                        "message": f"{'starts' if name == 'start_m' else 'ends'} {off * 1000:.0f} mm from "
                                   f"{places[name]} ({where} mm{median})"})
    med_d = float(np.median(durations))
    log_scatter = float(np.median(np.abs(np.log(durations / med_d))))
    tol_ratio = max(DEMONSTRATION_DURATION_RATIO, float(np.exp(2.0 * log_scatter)))
    ratio = duration / med_d
    if ratio > tol_ratio or ratio < 1.0 / tol_ratio:
        out.append({"field": "duration_s", "value": duration, "reference": med_d,
                    "message": f"lasts {duration:.2f} s, {ratio:.2f} times as long as {lasting} ({med_d:.2f} s{median})"})
    return out
