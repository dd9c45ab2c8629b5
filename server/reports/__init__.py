"""Reports domain: clinician PDFs and offline exports of sessions.

``render`` and ``export`` are pure functions of plain dicts (no database); the router builds those dicts
through the sessions and patients services.
"""

from server.reports.export import session_to_csv, session_to_json
from server.reports.render import render_patient_report, render_session_report

__all__ = ["render_patient_report", "render_session_report", "session_to_csv", "session_to_json"]
