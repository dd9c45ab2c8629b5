"""Small bounded memos for values recomputed every iteration from the same inputs.

A session recomputes the same things iteration after iteration — the prescribed force on the
same time grid, the intended path of a steady patient, each stored iteration's share of a fit.
The memos keep the last few, oldest out first. They are plain dicts, shared by sessions that run
in threads of one process, so eviction must not fail when another thread evicted first.
"""

from __future__ import annotations

from typing import Any

__all__ = ["remember"]


def remember(memo: dict, key: Any, value: Any, capacity: int) -> Any:
    """Store ``memo[key] = value``, evicting the oldest entries beyond ``capacity``; returns value."""
    while len(memo) >= capacity:
        try:
            memo.pop(next(iter(memo)), None)
        except (StopIteration, RuntimeError):  # emptied or changed by another thread meanwhile
            break
    memo[key] = value
    return value
