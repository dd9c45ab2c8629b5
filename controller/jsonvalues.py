"""Plain JSON values from the numerical core's results: one converter for the whole product.

A learner's state, an iteration's parameters and a session's export all hold numpy arrays and
scalars; :func:`jsonable` turns them into Python lists and numbers (dict keys into strings,
tuples into lists), so ``json.loads(json.dumps(jsonable(v))) == jsonable(v)``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["jsonable"]


def jsonable(v: Any, *, strict: bool = False) -> Any:
    """``v`` as plain JSON values.

    ``strict``: NaN and +-inf become None, as standard JSON (a database's JSON column, an export)
    requires; otherwise they stay floats (Python's ``json`` writes and reads them back).
    """
    if isinstance(v, Mapping):
        return {str(k): jsonable(x, strict=strict) for k, x in v.items()}
    if isinstance(v, list | tuple):
        if all(type(x) is float for x in v) and (not strict or all(map(math.isfinite, v))):
            return list(v)  # the common case (a learner's sample vectors), without a call per number
        return [jsonable(x, strict=strict) for x in v]
    if isinstance(v, np.ndarray):
        if not strict or v.dtype.kind in "biu" or (v.dtype.kind == "f" and bool(np.isfinite(v).all())):
            return v.tolist()  # plain Python numbers already (none of them NaN or inf, when strict)
        return jsonable(v.tolist(), strict=strict)
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return None if strict and not math.isfinite(f) else f
    return v
