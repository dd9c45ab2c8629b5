"""Patients, their virtual-patient model, and who may see them. No HTTP here.

Access rule: an admin sees every patient; a therapist only those assigned to them (a patient a
therapist creates is assigned to them). A patient someone may not see does not exist for them
(404, never 403, so codes cannot be probed).
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Select, exists, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.audit import service as audit
from server.auth.models import User
from server.errors import Conflict, NotFound, ValidationFailed, controller_error
from server.patients.models import Patient, PatientAssignment
from server.patients.schemas import PatientCreate, PatientUpdate, VirtualPatient

_EDITABLE = ("code", "display_name", "birth_year", "affected_side", "notes", "dims", "virtual_patient")


def infer_dims(vp: dict[str, Any]) -> int:
    """The task's axes from a virtual-patient description: 2 if any field is 2-D, else 1."""
    motion = vp.get("motion") or {}
    for key in ("start_m", "goal_m"):
        v = motion.get(key)
        if isinstance(v, list) and len(v) == 2:
            return 2
    x = motion.get("x_m")
    if isinstance(x, list) and x and isinstance(x[0], list) and len(x[0]) == 2:
        return 2
    k = vp.get("stiffness_n_per_m")
    if isinstance(k, list) and len(k) == 2:
        return 2
    return 1


def normalise_virtual_patient(vp: VirtualPatient | dict[str, Any], dims: int) -> dict[str, Any]:
    """Validate with the numerical core and return the model with every default filled in."""
    from controller.errors import InputError
    from controller.patient import parse_patient

    config = vp.as_config() if isinstance(vp, VirtualPatient) else vp
    try:
        return parse_patient(config, dims, field="virtual_patient").config
    except InputError as exc:
        raise controller_error(exc) from exc


def can_see(user: User, patient_id: Any) -> Any:
    """SQL condition: ``user`` may see patient ``patient_id`` (a column or a value)."""
    return exists().where(PatientAssignment.patient_id == patient_id, PatientAssignment.user_id == user.id)


def visible_patients(user: User) -> Select[Any]:
    q = select(Patient)
    if user.role != "admin":
        q = q.where(can_see(user, Patient.id))
    return q


def get_patient(db: Session, user: User, patient_id: int) -> Patient:
    """The patient, or 404 if it does not exist or ``user`` may not see it."""
    if user.role == "admin":
        patient = db.get(Patient, patient_id)
    else:  # one query: the row only if the therapist may see it
        patient = db.scalar(select(Patient).where(Patient.id == patient_id, can_see(user, Patient.id)))
    if patient is None:
        raise NotFound(f"no patient {patient_id}")
    return patient


def list_patients(
    db: Session, user: User, *, q: str | None, limit: int, offset: int
) -> tuple[list[Patient], int]:
    query = visible_patients(user)
    if q:
        query = query.where(Patient.code.startswith(q, autoescape=True))
    total = db.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = db.scalars(query.order_by(Patient.code).limit(limit).offset(offset)).all()
    return list(rows), total


def _snapshot(p: Patient) -> dict[str, Any]:
    return {k: getattr(p, k) for k in _EDITABLE}


def _code_taken(db: Session, code: str, *, other_than: int | None = None) -> bool:
    q = select(Patient.id).where(Patient.code == code)
    if other_than is not None:
        q = q.where(Patient.id != other_than)
    return db.scalar(q) is not None


def create_patient(db: Session, user: User, data: PatientCreate) -> Patient:
    vp_in = data.virtual_patient.as_config()
    dims = data.dims or infer_dims(vp_in)
    vp = normalise_virtual_patient(vp_in, dims)
    if _code_taken(db, data.code):
        raise Conflict(f"patient code {data.code!r} is taken")
    patient = Patient(
        code=data.code,
        display_name=data.display_name,
        birth_year=data.birth_year,
        affected_side=data.affected_side,
        notes=data.notes,
        dims=dims,
        virtual_patient=vp,
        created_by_id=user.id,
    )
    db.add(patient)
    try:
        db.flush()
    except IntegrityError as exc:
        db.rollback()
        raise Conflict(f"patient code {data.code!r} is taken") from exc
    db.add(PatientAssignment(patient_id=patient.id, user_id=user.id, assigned_by_id=user.id))
    audit.record(
        db,
        user,
        "patient.create",
        resource_type="patient",
        resource_id=patient.id,
        patient_id=patient.id,
        changes=_snapshot(patient),
    )
    db.commit()
    return patient


def update_patient(db: Session, user: User, patient: Patient, data: PatientUpdate) -> Patient:
    patch = data.model_dump(exclude_unset=True)
    for key in ("code", "display_name", "notes", "dims", "virtual_patient"):
        if key in patch and patch[key] is None:
            raise ValidationFailed(key, "may not be null")
    before = _snapshot(patient)
    if (
        "code" in patch
        and patch["code"] != patient.code
        and _code_taken(db, patch["code"], other_than=patient.id)
    ):
        raise Conflict(f"patient code {patch['code']!r} is taken")
    if "dims" in patch or "virtual_patient" in patch:
        dims = patch.get("dims") or patient.dims
        if dims != patient.dims and _has_demonstrations_of_other_dims(db, patient.id, dims):
            raise Conflict(
                f"the patient has {patient.dims}-D demonstrations; delete them before changing dims"
            )
        vp_in = (
            data.virtual_patient.as_config() if data.virtual_patient is not None else patient.virtual_patient
        )
        patch["virtual_patient"] = normalise_virtual_patient(vp_in, dims)
        patch["dims"] = dims
    for key, value in patch.items():
        setattr(patient, key, value)
    changes = audit.diff(before, _snapshot(patient))
    if changes:
        audit.record(
            db,
            user,
            "patient.update",
            resource_type="patient",
            resource_id=patient.id,
            patient_id=patient.id,
            changes=changes,
        )
    try:
        db.commit()
    except IntegrityError as exc:
        db.rollback()
        raise Conflict(f"patient code {patch.get('code')!r} is taken") from exc
    return patient


def _has_demonstrations_of_other_dims(db: Session, patient_id: int, dims: int) -> bool:
    from server.demonstrations.models import Demonstration

    return (
        db.scalar(select(exists().where(Demonstration.patient_id == patient_id, Demonstration.dims != dims)))
        or False
    )


def delete_patient(db: Session, user: User, patient: Patient) -> None:
    from server.sessions.models import ACTIVE_STATUSES, TherapySession

    active = db.scalar(
        select(
            exists().where(
                TherapySession.patient_id == patient.id, TherapySession.status.in_(ACTIVE_STATUSES)
            )
        )
    )
    if active:
        raise Conflict("the patient has a queued or running session; stop it first")
    # The audit entry keeps the pseudonymous code only: the record's personal data goes with it.
    audit.record(
        db,
        user,
        "patient.delete",
        resource_type="patient",
        resource_id=patient.id,
        patient_id=patient.id,
        changes={"code": patient.code},
    )
    db.delete(patient)
    db.commit()


def list_assignments(db: Session, patient: Patient) -> list[tuple[PatientAssignment, str]]:
    rows = db.execute(
        select(PatientAssignment, User.username)
        .join(User, User.id == PatientAssignment.user_id)
        .where(PatientAssignment.patient_id == patient.id)
        .order_by(User.username)
    ).all()
    return [(a, name) for a, name in rows]


def assign(db: Session, admin: User, patient: Patient, user_id: int) -> tuple[PatientAssignment, str, bool]:
    """Assign therapist ``user_id``; returns (assignment, username, created)."""
    therapist = db.get(User, user_id)
    if therapist is None:
        raise NotFound(f"no user {user_id}")
    if therapist.role != "therapist":
        raise ValidationFailed(
            "user_id", "only therapists are assigned to patients (admins see every patient)"
        )
    existing = db.get(PatientAssignment, (patient.id, user_id))
    if existing is not None:
        return existing, therapist.username, False
    a = PatientAssignment(patient_id=patient.id, user_id=user_id, assigned_by_id=admin.id)
    db.add(a)
    audit.record(
        db,
        admin,
        "patient.assign",
        resource_type="patient",
        resource_id=patient.id,
        patient_id=patient.id,
        changes={"user_id": user_id, "username": therapist.username},
    )
    try:
        db.commit()
    except IntegrityError:  # assigned concurrently: same outcome
        db.rollback()
        existing = db.get(PatientAssignment, (patient.id, user_id))
        if existing is None:
            raise
        return existing, therapist.username, False
    return a, therapist.username, True


def unassign(db: Session, admin: User, patient: Patient, user_id: int) -> None:
    a = db.get(PatientAssignment, (patient.id, user_id))
    if a is None:
        raise NotFound(f"user {user_id} is not assigned to patient {patient.id}")
    db.delete(a)
    audit.record(
        db,
        admin,
        "patient.unassign",
        resource_type="patient",
        resource_id=patient.id,
        patient_id=patient.id,
        changes={"user_id": user_id},
    )
    db.commit()
