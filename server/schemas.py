"""The base of every API schema (STYLE.md 9)."""

from __future__ import annotations

from typing import Generic, TypeVar

from pydantic import BaseModel, ConfigDict, Field

T = TypeVar("T")


class Schema(BaseModel):
    """Base of every request and response body: reads ORM objects, refuses NaN/inf and unknown fields."""

    model_config = ConfigDict(from_attributes=True, allow_inf_nan=False, extra="forbid")


class Page(Schema, Generic[T]):
    """One page of a list: ``items`` and the ``total`` number of matches."""

    items: list[T]
    total: int = Field(description="Number of matching items across all pages.")


class PageParams(BaseModel):
    """``?limit=&offset=`` of a list endpoint."""

    model_config = ConfigDict(extra="ignore")

    limit: int = Field(default=50, ge=1, le=500)
    offset: int = Field(default=0, ge=0)
