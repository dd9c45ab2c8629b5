"""Demonstrations: ``{t_s: [...], x_m: [[...], ...]}`` samples of a free movement."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import Field

from server.schemas import Page, Schema

MAX_SAMPLES = 100_000
MAX_RECORD_COUNT = 20


class DemonstrationCreate(Schema):
    t_s: list[float] = Field(
        max_length=MAX_SAMPLES,
        description="Sample times [s]: finite, strictly increasing, ≥ 20 samples and ≥ 0.2 s.",
    )
    x_m: list[list[float]] | list[float] = Field(
        max_length=MAX_SAMPLES,
        description="Handle positions [m], one row per sample with the patient's number of axes; "
        "inside the 342 × 330 mm workspace. A flat list is a 1-D movement.",
    )


class RecordRequest(Schema):
    count: int = Field(ge=1, le=MAX_RECORD_COUNT, description="How many free movements to record.")
    seed: int | None = Field(
        default=None, ge=0, le=2**32 - 1, description="Random seed; drawn (and stored) when omitted."
    )


class DemonstrationRead(Schema):
    id: int
    patient_id: int
    source: Literal["json", "csv", "recorded"]
    n_samples: int
    dims: int
    duration_s: float
    seed: int | None
    created_by_id: int | None
    created_at: datetime
    t_s: list[float] | None = Field(default=None, description="Omitted from lists with `samples=false`.")
    x_m: list[list[float]] | None = None


DemonstrationPage = Page[DemonstrationRead]
