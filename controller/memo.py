"""Small bounded memos for values recomputed every iteration from the same inputs.

A session recomputes the same things iteration after iteration — the prescribed force on the
same time grid, the intended path of a steady patient, each stored iteration's share of a fit.
The memos keep the last few, oldest out first. They are plain dicts, shared by sessions that run
in threads of one process, so eviction must not fail when another thread evicted first.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["remember", "recall", "recall_by_identity", "array_key"]


def remember(memo: dict, key: Any, value: Any, capacity: int) -> Any:
    """Store ``memo[key] = value``, evicting the oldest entries beyond ``capacity``; returns value."""
    while len(memo) >= capacity:
        try:
            memo.pop(next(iter(memo)), None)
        except (StopIteration, RuntimeError):  # emptied or changed by another thread meanwhile
            break
    memo[key] = value
    return value


def array_key(a: Any) -> tuple:
    """A memo key for an array's value: its shape, dtype and a hash of its bytes."""
    arr = np.ascontiguousarray(a)
    return (arr.shape, arr.dtype.str, hash(arr.tobytes()))


def _freeze(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, tuple):
        for v in value:
            _freeze(v)
    return value


def recall(memo: dict, key: Any, compute: Callable[[], Any], capacity: int) -> Any:
    """``memo[key]``, or ``compute()`` remembered there; its arrays are made read-only (a value
    shared by every caller that asks again must not be changed by one of them)."""
    hit = memo.get(key)
    if hit is None:
        hit = remember(memo, key, _freeze(compute()), capacity)
    return hit


def recall_by_identity(memo: dict, objs: tuple, extra: Any, compute: Callable[[], Any], capacity: int,
                       *, keep: bool = True) -> Any:
    """``compute()`` remembered for these very objects (not equal ones): the entry keeps them alive,
    so their ids cannot be reused by others while it stands. ``keep=False`` computes without
    remembering (an object that is rebuilt every time, such as a list read back from JSON)."""
    key = (tuple(map(id, objs)), extra)
    hit = memo.get(key)
    # (the key holds one id per object, so a hit keeps as many objects as were asked for)
    if hit is not None and all(map(operator.is_, hit[0], objs)):
        return hit[1]
    value = compute()
    if keep:
        remember(memo, key, (objs, value), capacity)
    return value
