"""Learned trajectories, versioned per patient and prescription."""

from __future__ import annotations

from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import JSON, ForeignKey, Index, String, UniqueConstraint
from sqlalchemy.orm import Mapped, mapped_column

from server.db import Base, NDArray, UTCDateTime, utcnow


class LearnedTrajectory(Base):
    """What a session learned; the newest one per prescription warm-starts the next session."""

    __tablename__ = "learned_trajectories"
    __table_args__ = (
        UniqueConstraint("prescription_id", "version"),
        Index("ix_learned_trajectories_patient_id_prescription_id", "patient_id", "prescription_id"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id", ondelete="CASCADE"))
    prescription_id: Mapped[int] = mapped_column(ForeignKey("prescriptions.id", ondelete="CASCADE"))
    session_id: Mapped[int | None] = mapped_column(ForeignKey("sessions.id", ondelete="SET NULL"), index=True)
    version: Mapped[int]
    method: Mapped[str] = mapped_column(String(32))
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON)
    t_s: Mapped[np.ndarray] = mapped_column(NDArray)  # (n,) [s]
    x_m: Mapped[np.ndarray] = mapped_column(NDArray)  # (n, dims) [m]
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
