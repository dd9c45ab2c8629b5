"""Uploading a demonstration that disagrees with the patient's others: stored, with warnings.

Oracle: the reproducer of best's demonstration-mismatch bug (tests/test_best_demo_mismatch.py) —
a patient reaching 0 -> 0.3 m in 2 s, three recorded demonstrations of that reach, and an
uploaded one of 0.02 -> 0.28 m in 1.2 s — must be flagged on its start, goal and duration; the
patient's own reach must not be. Physically absurd uploads are 422s naming the field
(tests/test_server_validation.py).
"""

from __future__ import annotations

import numpy as np


def _reach(start: float, goal: float, duration: float, n: int = 121) -> tuple[np.ndarray, np.ndarray]:
    t = np.round(np.linspace(0.0, duration, n), 3)
    u = t / duration
    return t, np.round(start + (goal - start) * (10 * u**3 - 15 * u**4 + 6 * u**5), 5)


def _csv(t: np.ndarray, x: np.ndarray) -> str:
    return "t,x\n" + "".join(f"{a:.3f},{b:.5f}\n" for a, b in zip(t, x, strict=True))


def test_an_upload_that_disagrees_with_the_others_is_stored_with_warnings(api) -> None:
    c = api.client
    _, h = api.therapist()
    motion = {"kind": "minimum_jerk", "start_m": [0.0], "goal_m": [0.3], "duration_s": 2.0}
    p = api.patient(h, virtual_patient={"stiffness_n_per_m": 100.0, "sensor_noise_n": 0.5, "motion": motion})
    url = f"/api/v1/patients/{p['id']}/demonstrations"

    # without other demonstrations the patient's profile is the reference
    r = c.post(url, content=_csv(*_reach(0.02, 0.28, 1.2)), headers={**h, "Content-Type": "text/csv"})
    assert r.status_code == 201, r.text
    assert {w["field"] for w in r.json()["warnings"]} == {"start_m", "goal_m", "duration_s"}
    assert "profile" in r.json()["warnings"][0]["message"]
    did = r.json()["id"]
    assert c.delete(f"{url}/{did}", headers=h).status_code == 204

    api.record(h, p["id"], count=3, seed=5)  # the patient's own reach
    r = c.post(url, content=_csv(*_reach(0.02, 0.28, 1.2)), headers={**h, "Content-Type": "text/csv"})
    assert r.status_code == 201, r.text
    warnings = {w["field"]: w for w in r.json()["warnings"]}
    assert set(warnings) == {"start_m", "goal_m", "duration_s"}, warnings
    assert warnings["start_m"]["value"] == [0.02] and warnings["start_m"]["reference"] == [0.0]
    assert warnings["goal_m"]["value"] == [0.28] and abs(warnings["goal_m"]["reference"][0] - 0.3) < 1e-3
    assert warnings["duration_s"]["value"] == 1.2 and warnings["duration_s"]["reference"] == 2.0
    assert "20 mm" in warnings["start_m"]["message"] and "3 other demonstrations" in warnings["start_m"]["message"]
    # stored all the same (a therapist decides), and a read of it carries no warnings
    assert c.get(f"{url}?samples=false", headers=h).json()["total"] == 4
    assert c.get(f"{url}/{r.json()['id']}", headers=h).json()["warnings"] == []

    # the patient's own reach, as JSON, agrees
    t, x = _reach(0.0, 0.3, 2.0, n=201)
    r = c.post(url, json={"t_s": t.tolist(), "x_m": x.tolist()}, headers=h)
    assert r.status_code == 201, r.text
    assert r.json()["warnings"] == []
