"""Demonstrations: free movements of the patient, as time and position samples."""

from __future__ import annotations

from datetime import datetime

import numpy as np
from sqlalchemy import BigInteger, CheckConstraint, ForeignKey, String
from sqlalchemy.orm import Mapped, mapped_column

from server.db import Base, NDArray, UTCDateTime, utcnow

SOURCES = ("json", "csv", "recorded")


class Demonstration(Base):
    __tablename__ = "demonstrations"
    __table_args__ = (CheckConstraint("source IN ('json', 'csv', 'recorded')", name="source"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    patient_id: Mapped[int] = mapped_column(ForeignKey("patients.id", ondelete="CASCADE"), index=True)
    source: Mapped[str] = mapped_column(String(16))
    n_samples: Mapped[int]
    dims: Mapped[int]
    t_s: Mapped[np.ndarray] = mapped_column(NDArray)  # (n,) [s]
    x_m: Mapped[np.ndarray] = mapped_column(NDArray)  # (n, dims) [m]
    seed: Mapped[int | None] = mapped_column(BigInteger)  # for recorded ones
    created_by_id: Mapped[int | None] = mapped_column(ForeignKey("users.id", ondelete="SET NULL"))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
