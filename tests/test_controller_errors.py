"""The core's error family: builtin bases, the field named, and a pickling round trip (worker processes)."""

from __future__ import annotations

import pickle

import pytest

from controller import errors


@pytest.mark.parametrize(
    "cls, base",
    [(errors.InputError, ValueError), (errors.ShapeError, ValueError), (errors.TimeGridError, ValueError),
     (errors.SafetyLimitError, ValueError), (errors.UnknownMethodError, KeyError),
     (errors.NumericalError, ArithmeticError)],
)
def test_errors_subclass_builtins_and_survive_pickling(cls: type, base: type) -> None:
    exc = cls("patient.tremor.amplitude_n", "must be <= 5.0")
    assert isinstance(exc, base) and isinstance(exc, errors.ControllerError)
    assert str(exc) == "patient.tremor.amplitude_n: must be <= 5.0"
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is cls and back.field == exc.field and back.message == exc.message and str(back) == str(exc)
