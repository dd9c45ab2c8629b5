"""Uploading a demonstration that disagrees with the patient's others: stored, with warnings.

Oracle: the reproducer of best's demonstration-mismatch bug (tests/test_best_demo_mismatch.py) —
a patient reaching 0 -> 0.3 m in 2 s, three recorded demonstrations of that reach, and an
uploaded one of 0.02 -> 0.28 m in 1.2 s — must be flagged on its start, goal and duration; the
patient's own reach must not be. Physically absurd uploads are 422s naming the field
(tests/test_server_validation.py).

Warnings last: every read (list and single) recomputes each demonstration's warnings against the
patient's other demonstrations as they are now, so the odd one stays flagged after the upload and
a deletion clears what it caused. Oracle: the upload's own response (the same comparison), and
the core's ``demonstration_consistency`` run directly on the stored samples.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _reach(start: float, goal: float, duration: float, n: int = 121) -> tuple[np.ndarray, np.ndarray]:
    t = np.round(np.linspace(0.0, duration, n), 3)
    u = t / duration
    return t, np.round(start + (goal - start) * (10 * u**3 - 15 * u**4 + 6 * u**5), 5)


def _csv(t: np.ndarray, x: np.ndarray) -> str:
    return "t,x\n" + "".join(f"{a:.3f},{b:.5f}\n" for a, b in zip(t, x, strict=True))


def _reaching_patient(api) -> tuple[dict[str, str], dict, str]:
    """A therapist's headers, a 1-D patient reaching 0 -> 0.3 m in 2 s, and its demonstrations' URL."""
    _, h = api.therapist()
    motion = {"kind": "minimum_jerk", "start_m": [0.0], "goal_m": [0.3], "duration_s": 2.0}
    p = api.patient(h, virtual_patient={"stiffness_n_per_m": 100.0, "sensor_noise_n": 0.5, "motion": motion})
    return h, p, f"/api/v1/patients/{p['id']}/demonstrations"


def test_an_upload_that_disagrees_with_the_others_is_stored_with_warnings(api) -> None:
    c = api.client
    h, p, url = _reaching_patient(api)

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
    assert (
        "20 mm" in warnings["start_m"]["message"]
        and "3 other demonstrations" in warnings["start_m"]["message"]
    )
    # stored all the same (a therapist decides), and a read of it carries the same warnings
    assert c.get(f"{url}?samples=false", headers=h).json()["total"] == 4
    assert c.get(f"{url}/{r.json()['id']}", headers=h).json()["warnings"] == r.json()["warnings"]

    # the patient's own reach, as JSON, agrees
    t, x = _reach(0.0, 0.3, 2.0, n=201)
    r = c.post(url, json={"t_s": t.tolist(), "x_m": x.tolist()}, headers=h)
    assert r.status_code == 201, r.text
    assert r.json()["warnings"] == []


def test_warnings_last_on_reads_and_follow_deletions(api) -> None:
    from controller.validation import demonstration_consistency

    c = api.client
    h, p, url = _reaching_patient(api)
    recorded = api.record(h, p["id"], count=3, seed=5)
    assert [d["warnings"] for d in recorded] == [
        [],
        [],
        [],
    ]  # the patient's own reach, each against the others
    odd = c.post(
        url, content=_csv(*_reach(0.02, 0.28, 1.2)), headers={**h, "Content-Type": "text/csv"}
    ).json()
    assert {w["field"] for w in odd["warnings"]} == {"start_m", "goal_m", "duration_s"}

    def listed(**params: Any) -> dict[str, Any]:
        r = c.get(url, params=params, headers=h)
        assert r.status_code == 200, r.text
        return r.json()

    page = listed(samples="false")
    by_id = {d["id"]: d["warnings"] for d in page["items"]}
    assert by_id[odd["id"]] == odd["warnings"]  # still flagged on a later read, with or without samples
    assert all(by_id[d["id"]] == [] for d in recorded)  # the median of the others is robust to one odd one
    assert listed()["items"][3]["warnings"] == odd["warnings"]
    # a page of one is judged against all the others, not against the page
    (alone,) = listed(limit=1, offset=3, samples="false")["items"]
    assert alone["id"] == odd["id"] and alone["warnings"] == odd["warnings"]
    # the oracle: the core on the stored samples, the odd one against the three others
    full = {d["id"]: d for d in listed()["items"]}
    others = [(np.array(full[d["id"]]["t_s"]), np.array(full[d["id"]]["x_m"])) for d in recorded]
    direct = demonstration_consistency(
        np.array(full[odd["id"]]["t_s"]), np.array(full[odd["id"]]["x_m"]), others
    )
    assert odd["warnings"] == direct

    # deleting the odd one out clears its flags; deleting recorded ones until the odd one is alone
    # makes the profile (0 -> 0.3 m in 2 s) its reference
    assert c.delete(f"{url}/{odd['id']}", headers=h).status_code == 204
    assert [d["warnings"] for d in listed(samples="false")["items"]] == [[], [], []]
    odd2 = c.post(
        url, content=_csv(*_reach(0.02, 0.28, 1.2)), headers={**h, "Content-Type": "text/csv"}
    ).json()
    for d in recorded:
        assert c.delete(f"{url}/{d['id']}", headers=h).status_code == 204
    (lone,) = listed()["items"]
    assert lone["id"] == odd2["id"] and {w["field"] for w in lone["warnings"]} == {
        "start_m",
        "goal_m",
        "duration_s",
    }
    assert all("profile" in w["message"] for w in lone["warnings"])
    assert c.get(f"{url}/{odd2['id']}", headers=h).json()["warnings"] == lone["warnings"]


def test_listing_demonstrations_is_one_query_whatever_their_number(api) -> None:
    """No query per demonstration: the samples are columns of the row and the warnings are computed
    from the one query that loads them (counted with SQLAlchemy's cursor events)."""
    from sqlalchemy import event

    c = api.client
    _, h = api.therapist()
    p = api.patient(h)
    url = f"/api/v1/patients/{p['id']}/demonstrations"
    engine = api.app.state.db.engine
    counts = []
    for add, n in ((2, 2), (6, 8)):
        api.record(h, p["id"], count=add)
        seen: list[str] = []

        def count(conn: Any, cursor: Any, statement: str, *args: Any, seen: list[str] = seen) -> None:
            if "demonstrations" in statement:
                seen.append(statement)

        event.listen(engine, "before_cursor_execute", count)
        try:
            r = c.get(url, params={"samples": "false"}, headers=h)
        finally:
            event.remove(engine, "before_cursor_execute", count)
        assert r.status_code == 200 and r.json()["total"] == n, r.text
        counts.append(len(seen))
    assert counts[0] == counts[1] == 1, counts
