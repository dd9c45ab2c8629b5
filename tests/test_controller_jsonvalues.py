"""controller.jsonvalues.jsonable: numpy values as plain JSON, the same after a JSON round trip."""

from __future__ import annotations

import json
import math

import numpy as np

from controller.jsonvalues import jsonable


def test_numpy_values_become_plain_json_that_round_trips() -> None:
    value = {
        "K": np.array([[150.0, 20.0], [20.0, 110.0]]),
        "j": np.int64(3),
        "ok": np.bool_(True),
        "eta": np.float32(0.5),
        "pair": (1, np.float64(2.5)),
        7: [np.arange(3), {"x": np.zeros((2, 1))}],
    }
    out = jsonable(value)
    assert out == {"K": [[150.0, 20.0], [20.0, 110.0]], "j": 3, "ok": True, "eta": 0.5, "pair": [1, 2.5],
                   "7": [[0, 1, 2], {"x": [[0.0], [0.0]]}]}
    assert type(out["j"]) is int and type(out["ok"]) is bool and type(out["eta"]) is float
    assert json.loads(json.dumps(out)) == out


def test_non_finite_numbers_stay_floats_unless_strict() -> None:
    value = {"a": np.array([1.0, np.nan]), "b": [math.inf, 2.0], "c": np.float64(-np.inf), "d": float("nan")}
    loose = jsonable(value)
    assert math.isnan(loose["a"][1]) and loose["b"][0] == math.inf and loose["c"] == -math.inf
    strict = jsonable(value, strict=True)
    assert strict == {"a": [1.0, None], "b": [None, 2.0], "c": None, "d": None}
    json.dumps(strict, allow_nan=False)  # standard JSON
