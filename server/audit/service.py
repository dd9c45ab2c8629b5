"""Writing and reading the audit log. ``record`` joins the caller's transaction: the change and its
audit entry are committed together or not at all."""

from __future__ import annotations

import datetime as _dt
from typing import TYPE_CHECKING, Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.audit.models import AuditEvent

if TYPE_CHECKING:
    from server.auth.models import User

SYSTEM_ACTOR = "system"


def _plain(v: Any) -> Any:
    if isinstance(v, _dt.datetime):
        return v.isoformat()
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def diff(before: dict[str, Any], after: dict[str, Any]) -> dict[str, Any]:
    """``{field: {"from": old, "to": new}}`` for the fields that changed."""
    return {
        k: {"from": _plain(before.get(k)), "to": _plain(after.get(k))}
        for k in after
        if before.get(k) != after.get(k)
    }


def record(
    db: Session,
    actor: User | None,
    action: str,
    *,
    resource_type: str,
    resource_id: int | None,
    patient_id: int | None = None,
    changes: dict[str, Any] | None = None,
) -> AuditEvent:
    event = AuditEvent(
        actor_id=actor.id if actor is not None else None,
        actor=actor.username if actor is not None else SYSTEM_ACTOR,
        action=action,
        resource_type=resource_type,
        resource_id=resource_id,
        patient_id=patient_id,
        changes=_plain(changes) if changes is not None else None,
    )
    db.add(event)
    return event


def list_events(
    db: Session, *, patient_id: int | None = None, limit: int = 100, offset: int = 0
) -> tuple[list[AuditEvent], int]:
    q = select(AuditEvent)
    if patient_id is not None:
        q = q.where(AuditEvent.patient_id == patient_id)
    total = db.scalar(select(func.count()).select_from(q.subquery())) or 0
    rows = db.scalars(
        q.order_by(AuditEvent.at.desc(), AuditEvent.id.desc()).limit(limit).offset(offset)
    ).all()
    return list(rows), total
