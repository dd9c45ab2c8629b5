"""Demonstrations: checked by the numerical core (finite, increasing time, long enough, inside the
workspace, the patient's number of axes) and stored as arrays."""

from __future__ import annotations

import secrets
from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.audit import service as audit
from server.auth.models import User
from server.demonstrations.models import Demonstration
from server.demonstrations.schemas import DemonstrationRead
from server.errors import NotFound, controller_error
from server.patients.models import Patient


def check(t_s: Any, x_m: Any, dims: int, *, field: str) -> tuple[np.ndarray, np.ndarray]:
    """``(t (n,), x (n, dims))`` or a 422 naming ``{field}.t_s`` / ``{field}.x_m`` (no prefix if empty):
    the core's trajectory checks, and what no arm on the H-MAN can have made (longer than a minute,
    faster than the handle may move)."""
    from controller.errors import InputError
    from controller.validation import check_demonstration, check_trajectory

    try:
        t, x = check_trajectory(t_s, x_m, field="demonstration", dims=dims)
        check_demonstration(t, x, field="demonstration")
        return t, x
    except InputError as exc:
        raise controller_error(exc, "demonstration", field) from exc


def _profile_reference(patient: Patient) -> tuple[np.ndarray, np.ndarray, float] | None:
    """``(start, goal, duration)`` of the patient's profile movement, or None if the core refuses it
    (a profile the core refuses is reported where it is used, not here)."""
    from controller.errors import InputError
    from controller.patient import parse_patient

    try:
        model = parse_patient(patient.virtual_patient, patient.dims)
    except InputError:
        return None
    return (model.start, model.goal, model.duration_s)


def current_warnings(patient: Patient, demos: Sequence[Demonstration]) -> dict[int, list[dict[str, Any]]]:
    """Each of the patient's demonstrations' warnings as they stand now, by id: where it disagrees
    markedly with all the patient's *other* demonstrations (leave one out; a lone demonstration is
    compared with the patient's profile), as ``[{field, message, value, reference}]``.

    Recomputed from the stored samples on every read rather than stored: deleting or adding a
    demonstration changes the others' medians, so a stored flag would go stale. The check reads
    only each demonstration's first and last samples, so it costs nothing next to loading them.
    ``demos`` must be all of the patient's demonstrations (:func:`all_for`), not one page of them.
    """
    from controller.validation import demonstration_consistency

    pairs = [(d.t_s, d.x_m) for d in demos]
    reference = _profile_reference(patient) if len(pairs) == 1 else None
    return {
        d.id: demonstration_consistency(d.t_s, d.x_m, pairs[:i] + pairs[i + 1 :], reference=reference)
        for i, d in enumerate(demos)
    }


def to_read(
    d: Demonstration, *, samples: bool = True, warnings: list[dict[str, Any]] | None = None
) -> DemonstrationRead:
    return DemonstrationRead.model_validate(
        {
            "id": d.id,
            "patient_id": d.patient_id,
            "source": d.source,
            "n_samples": d.n_samples,
            "dims": d.dims,
            "duration_s": float(d.t_s[-1] - d.t_s[0]),
            "seed": d.seed,
            "created_by_id": d.created_by_id,
            "created_at": d.created_at,
            "t_s": d.t_s.tolist() if samples else None,
            "x_m": d.x_m.tolist() if samples else None,
            "warnings": warnings or [],
        }
    )


def _add(
    db: Session,
    user: User,
    patient: Patient,
    t: np.ndarray,
    x: np.ndarray,
    source: str,
    seed: int | None = None,
) -> Demonstration:
    d = Demonstration(
        patient_id=patient.id,
        source=source,
        n_samples=int(t.shape[0]),
        dims=int(x.shape[1]),
        t_s=t,
        x_m=x,
        seed=seed,
        created_by_id=user.id,
    )
    db.add(d)
    db.flush()
    audit.record(
        db,
        user,
        "demonstration.create",
        resource_type="demonstration",
        resource_id=d.id,
        patient_id=patient.id,
        changes={"source": source, "n_samples": d.n_samples, "seed": seed},
    )
    return d


def upload(
    db: Session, user: User, patient: Patient, t_s: Any, x_m: Any, *, source: str
) -> tuple[Demonstration, list[dict[str, Any]]]:
    """Store an uploaded demonstration; returns it and where it disagrees with the patient's others
    (the same warnings a later read of it gives while the others do not change)."""
    t, x = check(t_s, x_m, patient.dims, field="csv" if source == "csv" else "")
    d = _add(db, user, patient, t, x, source)
    db.commit()
    return d, current_warnings(patient, all_for(db, patient.id))[d.id]


def record(
    db: Session, user: User, patient: Patient, count: int, seed: int | None
) -> list[tuple[Demonstration, list[dict[str, Any]]]]:
    """Record ``count`` free movements of the virtual patient (all or none are stored); each with
    its current warnings."""
    from controller.errors import InputError
    from controller.patient import record_demonstrations

    seed = secrets.randbits(32) if seed is None else seed
    try:
        demos = record_demonstrations(patient.virtual_patient, patient.dims, count, seed)
    except InputError as exc:
        raise controller_error(exc) from exc
    out = []
    for t, x in demos:
        t, x = check(t, x, patient.dims, field="")
        out.append(_add(db, user, patient, t, x, "recorded", seed))
    db.commit()
    warnings = current_warnings(patient, all_for(db, patient.id))
    return [(d, warnings[d.id]) for d in out]


def list_for(
    db: Session, patient: Patient, *, limit: int, offset: int
) -> tuple[list[tuple[Demonstration, list[dict[str, Any]]]], int]:
    """One page of the patient's demonstrations, each with its current warnings, and the total.

    One query loads all of the patient's demonstrations (samples are columns of the row, so no
    query per demonstration): every one's warnings depend on all the others, not only the page's.
    A patient has a handful of demonstrations; the page is cut here."""
    demos = all_for(db, patient.id)
    warnings = current_warnings(patient, demos)
    return [(d, warnings[d.id]) for d in demos[offset : offset + limit]], len(demos)


def all_for(db: Session, patient_id: int) -> list[Demonstration]:
    return list(
        db.scalars(
            select(Demonstration).where(Demonstration.patient_id == patient_id).order_by(Demonstration.id)
        )
    )


def get_with_warnings(
    db: Session, patient: Patient, demonstration_id: int
) -> tuple[Demonstration, list[dict[str, Any]]]:
    """One of the patient's demonstrations (or a 404) with its current warnings."""
    d = get_for(db, patient, demonstration_id)
    return d, current_warnings(patient, all_for(db, patient.id))[d.id]


def get_for(db: Session, patient: Patient, demonstration_id: int) -> Demonstration:
    d = db.get(Demonstration, demonstration_id)
    if d is None or d.patient_id != patient.id:
        raise NotFound(f"patient {patient.id} has no demonstration {demonstration_id}")
    return d


def delete(db: Session, user: User, patient: Patient, d: Demonstration) -> None:
    audit.record(
        db,
        user,
        "demonstration.delete",
        resource_type="demonstration",
        resource_id=d.id,
        patient_id=patient.id,
        changes={"source": d.source, "n_samples": d.n_samples},
    )
    db.delete(d)
    db.commit()
