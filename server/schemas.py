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


class ErrorBody(Schema):
    """Every 4xx/5xx response."""

    error: str = Field(description="A machine-readable code: `not_found`, `unauthorized`, `conflict`, ….")
    detail: str = Field(description="What went wrong, for a person.")


class FieldError(Schema):
    field: str = Field(
        description="A dotted path into the request, e.g. `profile.magnitude_n` or `x_m[3][0]`."
    )
    message: str


class ValidationErrorBody(ErrorBody):
    """A 422: the request names an invalid field."""

    field: str = Field(description="The first invalid field.")
    errors: list[FieldError]


ERROR_RESPONSES: dict[int | str, dict[str, object]] = {
    401: {"model": ErrorBody, "description": "No valid bearer token."},
    403: {"model": ErrorBody, "description": "The account's role may not do this."},
    404: {"model": ErrorBody, "description": "No such resource, or not one the caller may see."},
    409: {"model": ErrorBody, "description": "The resource's state does not allow this."},
    422: {"model": ValidationErrorBody, "description": "An invalid field (named in `field`)."},
}
