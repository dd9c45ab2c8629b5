from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import Field

from server.schemas import Page, Schema


class LearnedTrajectoryRead(Schema):
    """What a session learned: the learner's parameters and the learned trajectory's samples."""

    id: int
    patient_id: int
    prescription_id: int
    session_id: int | None
    version: int = Field(description="1, 2, … per prescription; the newest warm-starts the next session.")
    method: str
    parameters: dict[str, Any]
    created_at: datetime
    t_s: list[float] | None = Field(
        default=None, description="Sample times [s] (omitted with `samples=false`)."
    )
    x_m: list[list[float]] | None = Field(default=None, description="Learned trajectory x̂_d [m], (n, dims).")


LearnedTrajectoryPage = Page[LearnedTrajectoryRead]
