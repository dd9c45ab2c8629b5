"""Reading an uploaded demonstration: JSON ``{t_s, x_m}``, or CSV with columns ``t,x[,y]``."""

from __future__ import annotations

import csv
import io
import json
import math
from typing import Any

from pydantic import TypeAdapter, ValidationError

from server.demonstrations.schemas import MAX_SAMPLES, DemonstrationCreate
from server.errors import ValidationFailed, request_validation_errors

_HEADERS = {"t": "t", "t_s": "t", "time": "t", "x": "x", "x_m": "x", "y": "y", "y_m": "y"}
_ADAPTER = TypeAdapter(DemonstrationCreate)


def from_json(raw: bytes) -> tuple[list[float], Any]:
    try:
        body = json.loads(raw)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValidationFailed("body", f"the request body is not valid JSON ({exc})") from exc
    try:
        data = _ADAPTER.validate_python(body)
    except ValidationError as exc:
        errors: list[dict[str, Any]] = [dict(e) for e in exc.errors()]
        raise ValidationFailed.many(request_validation_errors(errors, body)) from exc
    return data.t_s, data.x_m


def from_csv(raw: bytes) -> tuple[list[float], list[list[float]]]:
    """Rows ``t,x`` (1-D) or ``t,x,y`` (2-D) [s, m]; an optional header row names the columns."""
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValidationFailed("csv", "is not UTF-8 text") from exc
    rows = [(n, r) for n, r in enumerate(csv.reader(io.StringIO(text)), start=1) if any(c.strip() for c in r)]
    if not rows:
        raise ValidationFailed("csv", "is empty: expected rows t,x or t,x,y")
    columns = ["t", "x", "y"]
    first_line, first = rows[0]
    if any(not _is_number(c) for c in first):
        names = [_HEADERS.get(c.strip().lower()) for c in first]
        if names not in (["t", "x"], ["t", "x", "y"]):
            raise ValidationFailed(f"csv[{first_line}]", f"header {first!r} must be t,x or t,x,y")
        rows = rows[1:]
        columns = [n for n in names if n]
    if not rows:
        raise ValidationFailed("csv", "has a header but no samples")
    if len(rows) > MAX_SAMPLES:
        raise ValidationFailed("csv", f"has {len(rows)} samples; at most {MAX_SAMPLES}")
    width = len(rows[0][1])
    if width not in (2, 3):
        raise ValidationFailed(f"csv[{rows[0][0]}]", f"has {width} columns; expected t,x or t,x,y")
    t: list[float] = []
    x: list[list[float]] = []
    for line, row in rows:
        if len(row) != width:
            raise ValidationFailed(f"csv[{line}]", f"has {len(row)} columns; the first sample has {width}")
        values = []
        for name, cell in zip(columns, row, strict=False):
            try:
                v = float(cell)
            except ValueError:
                raise ValidationFailed(f"csv[{line}].{name}", f"{cell.strip()!r} is not a number") from None
            if not math.isfinite(v):
                raise ValidationFailed(f"csv[{line}].{name}", "must be finite (not NaN or inf)")
            values.append(v)
        t.append(values[0])
        x.append(values[1:])
    return t, x


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True
