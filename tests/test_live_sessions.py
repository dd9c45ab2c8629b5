"""Realtime sessions through the HTTP API, on SQLite and PostgreSQL: paced at the wall clock, each
iteration committed as it completes, a stop that halts within a tick and keeps what was completed;
the dashboard's previews, its static files, and who may use the live routes.

Oracles: the wall clock (a session of n movements of T s with rests R takes n·T + (n−1)·R); the
papers' laws (ilc-prescribed-force's assistive ``f_d = −5 sin(πt/2)`` for a reach in +x;
dmp-trajectory-learning's resistive ``4 d^0.5``); a DMP reaches its goal.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from server.live.config import LiveSettings
from tests.conftest import Api, assert_error, make_settings

MOVE_S = 0.5
REST_S = 0.3
VP = {
    "stiffness_n_per_m": 100.0,
    "motion": {"kind": "minimum_jerk", "start_m": [0.02], "goal_m": [0.30], "duration_s": MOVE_S},
    "speed_variation": 0.0,
    "sensor_noise_n": 0.3,
}
ASSIST = {
    "name": "assist",
    "mode": "assistive",
    "profile": {"kind": "sine", "amplitude_n": 5.0, "omega_rad_s": math.pi / 2},
}


@contextmanager
def live_api(db_url: str, tmp_path: Path, rest_s: float) -> Iterator[Api]:
    from fastapi.testclient import TestClient

    from server.app import create_app

    app = create_app(make_settings(db_url, tmp_path / "data", realtime_rest_s=rest_s))
    app.state.live_settings = LiveSettings(viser_enabled=False)
    with TestClient(app) as c:
        yield Api(c)


@pytest.fixture
def api(db_url: str, tmp_path: Path) -> Iterator[Api]:
    with live_api(db_url, tmp_path, REST_S) as a:
        yield a


@pytest.fixture
def therapist(api: Api) -> dict[str, str]:
    return api.therapist()[1]


def until(pred: Callable[[], Any], timeout: float = 30.0, period: float = 0.005) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(period)
    raise AssertionError(f"not true after {timeout} s")


def loop_timing(api: Api) -> dict[str, Any]:
    r = api.client.get("/api/v1/live/loop", headers=api.admin)
    assert r.status_code == 200, r.text
    return r.json()


def setup_patient(
    api: Api, h: dict[str, str], move_s: float = MOVE_S
) -> tuple[dict[str, Any], dict[str, Any]]:
    vp = {**VP, "motion": {**VP["motion"], "duration_s": move_s}}
    p = api.patient(h, virtual_patient=vp)
    return p, api.prescription(h, p["id"], **ASSIST)


def test_a_realtime_session_runs_on_the_wall_clock_and_commits_each_iteration(
    api: Api, therapist: dict[str, str]
) -> None:
    p, rx = setup_patient(api, therapist)
    t0 = time.monotonic()
    s = api.start_session(therapist, p["id"], rx["id"], pace="realtime", iterations=3)
    # the first iteration is in the database while the session still runs
    first = api.wait(
        therapist,
        s["id"],
        until=lambda x: x["completed_iterations"] >= 1 or x["status"] not in ("queued", "running"),
    )
    assert first["status"] == "running" and first["completed_iterations"] == 1
    assert len(first["iterations"]) == 1 and first["iterations"][0]["index"] == 1
    done = api.wait(therapist, s["id"])
    wall = time.monotonic() - t0
    assert done["status"] == "completed" and done["completed_iterations"] == 3, done
    assert [i["index"] for i in done["iterations"]] == [1, 2, 3]
    assert all(i["duration_s"] == pytest.approx(MOVE_S) for i in done["iterations"])
    assert wall >= 3 * MOVE_S + 2 * REST_S
    timing = loop_timing(api)
    assert timing["iterations"] == 3 and timing["ticks"] == 3 * int(MOVE_S * 1000)
    # paced on the wall clock: the typical tick is on time (its lateness figures, max and p99 included,
    # are the benchmark's, bench_live.py: a loaded machine may delay a few ticks, never the median)
    assert 0.0 <= timing["late_p50_ms"] < 5.0 and timing["late_max_ms"] >= timing["late_p50_ms"]
    traj = api.client.get(f"/api/v1/patients/{p['id']}/trajectories", headers=therapist).json()
    assert traj["total"] == 1 and traj["items"][0]["session_id"] == s["id"]
    view = api.app.state.live.bus.view(s["id"])
    assert view["status"] == "completed" and view["phase"] == "finished" and len(view["summaries"]) == 3


def test_a_stop_halts_within_a_tick_and_keeps_the_completed_iterations(
    api: Api, therapist: dict[str, str]
) -> None:
    p, rx = setup_patient(api, therapist, move_s=1.0)
    s = api.start_session(therapist, p["id"], rx["id"], pace="realtime", iterations=4)
    bus = api.app.state.live.bus
    until(lambda: (v := bus.view(s["id"])) and v["iteration"] == 2 and v["phase"] == "moving")
    time.sleep(0.3)
    t_stop = time.monotonic()
    r = api.client.post(f"/api/v1/sessions/{s['id']}/stop", headers=therapist)
    assert r.status_code == 202, r.text
    done = api.wait(therapist, s["id"])
    assert time.monotonic() - t_stop < 2.0  # halt, a 0.3 s hold, commit
    assert done["status"] == "stopped" and done["completed_iterations"] == 1, done
    assert [i["index"] for i in done["iterations"]] == [1] and done["error"] is None
    timing = loop_timing(api)
    assert timing["stops"] == 1 and timing["stop_latency_ticks_max"] <= 2
    _, tick = bus.tick(s["id"])
    assert tick is not None and tick["halted"] and tick["f_d"] == 0.0
    # what the completed iteration taught is kept, and a resume continues from it
    traj = api.client.get(f"/api/v1/patients/{p['id']}/trajectories", headers=therapist).json()
    assert traj["total"] == 1
    r = api.client.post(f"/api/v1/sessions/{s['id']}/resume", headers=therapist)
    assert r.status_code == 202, r.text
    api.wait(therapist, s["id"], until=lambda x: x["completed_iterations"] >= 2)
    r = api.client.post(f"/api/v1/sessions/{s['id']}/stop", headers=therapist)
    assert api.wait(therapist, s["id"])["status"] == "stopped"


def resting_session(api: Api) -> tuple[dict[str, str], dict[str, Any]]:
    """A realtime session of 3 movements, resting after its first; the therapist's headers and it."""
    h = api.therapist()[1]
    p, rx = setup_patient(api, h)
    s = api.start_session(h, p["id"], rx["id"], pace="realtime", iterations=3)
    bus = api.app.state.live.bus
    until(lambda: (v := bus.view(s["id"])) and v["phase"] == "resting")
    return h, s


def test_a_stop_during_the_rest_ends_the_session_at_once(db_url: str, tmp_path: Path) -> None:
    with live_api(db_url, tmp_path, rest_s=3.0) as api:
        h, s = resting_session(api)
        assert api.app.state.live.bus.view(s["id"])["phase_left_s"] > 2.0
        t_stop = time.monotonic()
        api.client.post(f"/api/v1/sessions/{s['id']}/stop", headers=h)
        done = api.wait(h, s["id"])
        assert time.monotonic() - t_stop < 1.0
        assert done["status"] == "stopped" and done["completed_iterations"] == 1


def test_a_shutdown_during_the_rest_interrupts_the_session(db_url: str, tmp_path: Path) -> None:
    """The server shuts down while the patient rests between movements, and the live domain's
    cleanup outlasts the rest (viser's stop can take a second). The session must not start its next
    movement on the control loop that cleanup has just closed: it is ``interrupted``, resumable,
    with its completed iteration, not ``failed``."""
    with live_api(db_url, tmp_path, rest_s=1.0) as api:
        h, s = resting_session(api)
        pool = api.app.state.live.pool
        close = pool.close

        def slow_close() -> None:
            close()
            time.sleep(1.5)  # the rest ends while the live domain is still closing

        pool.close = slow_close  # type: ignore[method-assign]
    with live_api(db_url, tmp_path, rest_s=1.0) as api:
        done = api.session(h, s["id"])
        assert done["status"] == "interrupted" and done["completed_iterations"] == 1, done
        r = api.client.post(f"/api/v1/sessions/{s['id']}/resume", headers=h)
        assert r.status_code == 202, r.text
        done = api.wait(h, s["id"])
        assert done["status"] == "completed" and [i["index"] for i in done["iterations"]] == [1, 2, 3]


def test_a_dead_control_loop_interrupts_the_session_which_resumes(
    api: Api, therapist: dict[str, str]
) -> None:
    import os
    import signal

    p, rx = setup_patient(api, therapist, move_s=1.0)
    s = api.start_session(therapist, p["id"], rx["id"], pace="realtime", iterations=3)
    bus = api.app.state.live.bus
    until(lambda: (v := bus.view(s["id"])) and v["iteration"] == 2 and v["phase"] == "moving")
    (pid,) = api.app.state.live.pool.pids()
    os.kill(pid, signal.SIGKILL)  # the loop's process dies in the middle of a movement
    done = api.wait(therapist, s["id"])
    assert done["status"] == "interrupted" and done["completed_iterations"] == 1, done
    assert "resume" in (done["error"] or "")
    r = api.client.post(f"/api/v1/sessions/{s['id']}/resume", headers=therapist)
    assert r.status_code == 202, r.text
    done = api.wait(therapist, s["id"])
    assert done["status"] == "completed" and [i["index"] for i in done["iterations"]] == [1, 2, 3]
    assert api.app.state.live.pool.pids() != [pid]  # a new process paced the rest


def test_a_control_loop_that_cannot_start_interrupts_the_session_which_resumes(
    api: Api, therapist: dict[str, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from server.live.loop import LoopError

    pool = api.app.state.live.pool
    acquire = pool.acquire

    def refuse(timeout: float = 60.0) -> Any:
        raise LoopError("the control-loop process did not start in 60 s")

    monkeypatch.setattr(pool, "acquire", refuse)
    p, rx = setup_patient(api, therapist)
    s = api.start_session(therapist, p["id"], rx["id"], pace="realtime", iterations=2)
    done = api.wait(therapist, s["id"])
    assert done["status"] == "interrupted" and done["completed_iterations"] == 0, done
    assert "could not be started" in done["error"] and "resume" in done["error"]
    monkeypatch.setattr(pool, "acquire", acquire)
    r = api.client.post(f"/api/v1/sessions/{s['id']}/resume", headers=therapist)
    assert r.status_code == 202, r.text
    done = api.wait(therapist, s["id"])
    assert done["status"] == "completed" and [i["index"] for i in done["iterations"]] == [1, 2]


def test_fast_sessions_are_not_paced(api: Api, therapist: dict[str, str]) -> None:
    p, rx = setup_patient(api, therapist, move_s=2.0)
    t0 = time.monotonic()
    s = api.start_session(therapist, p["id"], rx["id"], pace="fast", iterations=4)
    done = api.wait(therapist, s["id"])
    assert done["status"] == "completed" and time.monotonic() - t0 < 4 * 2.0
    assert loop_timing(api)["iterations"] == 0
    # the bus still has the per-iteration figures and the last iteration's trace for the dashboard
    view = api.app.state.live.bus.view(s["id"])
    assert len(view["summaries"]) == 4
    assert api.app.state.live.bus.rows_since(s["id"], None, 0)[0] == 4


def test_realtime_sessions_rest_two_seconds_unless_configured(monkeypatch: pytest.MonkeyPatch) -> None:
    from server.config import Settings
    from server.live.lifespan import DEFAULT_REST_S, rest_s

    monkeypatch.delenv("PHRI_REALTIME_REST_S", raising=False)
    assert rest_s(Settings()) == DEFAULT_REST_S == 2.0
    assert rest_s(Settings(realtime_rest_s=0.0)) == 0.0  # set: even to no rest at all
    monkeypatch.setenv("PHRI_REALTIME_REST_S", "0.7")
    assert rest_s(Settings()) == 0.7


# -- previews -----------------------------------------------------------------------------------


def preview(api: Api, h: dict[str, str], pid: int, mode: str, profile: dict[str, Any]) -> Any:
    return api.client.post(
        f"/api/v1/patients/{pid}/preview/force-law", headers=h, json={"mode": mode, "profile": profile}
    )


def test_the_force_law_preview_is_the_papers_law(api: Api, therapist: dict[str, str]) -> None:
    vp = {**VP, "motion": {"kind": "minimum_jerk", "start_m": [0.0], "goal_m": [0.3], "duration_s": 1.0}}
    p = api.patient(therapist, virtual_patient=vp)
    r = preview(
        api, therapist, p["id"], "assistive", {"kind": "sine", "amplitude_n": 5.0, "omega_rad_s": math.pi / 2}
    )
    assert r.status_code == 200, r.text
    body = r.json()
    t = np.asarray(body["t_s"])
    np.testing.assert_allclose(
        body["f_d_n"], -5.0 * np.sin(np.pi * t / 2), atol=1e-3
    )  # ilc-prescribed-force §IV
    assert body["peak_n"] == 5.0 and body["duration_s"] == 1.0
    r = preview(api, therapist, p["id"], "resistive", {"kind": "power", "coefficient": 4.0, "exponent": 0.5})
    body = r.json()
    tau = np.asarray(body["t_s"]) / 1.0
    d = 0.3 * (
        10 * tau**3 - 15 * tau**4 + 6 * tau**5
    )  # the minimum-jerk reach (ilc-prescribed-force Eq. (39))
    np.testing.assert_allclose(body["distance_m"], d, atol=1e-5)
    r01 = np.clip(tau / 0.1, 0.0, 1.0)  # power laws ramp in over 0.1 s (controller.forces.POWER_RAMP_S)
    np.testing.assert_allclose(
        body["f_d_n"], 4.0 * np.sqrt(d) * r01**3 * (10 - 15 * r01 + 6 * r01**2), atol=2e-3
    )  # dmp-trajectory-learning's 4 d^0.5
    assert body["f_d_n"][-1] == pytest.approx(4.0 * math.sqrt(0.3), abs=2e-3)
    r = preview(api, therapist, p["id"], "none", {"kind": "constant", "magnitude_n": 3.0})
    assert all(v == 0.0 for v in r.json()["f_d_n"])


def test_an_impossible_law_is_refused_naming_the_field(api: Api, therapist: dict[str, str]) -> None:
    p = api.patient(therapist, virtual_patient=VP)
    r = preview(
        api, therapist, p["id"], "assistive", {"kind": "sine", "amplitude_n": 25.0, "omega_rad_s": 1.0}
    )
    assert_error(r, 422, field="profile.amplitude_n")
    r = preview(api, therapist, p["id"], "resistive", {"kind": "power", "coefficient": 60.0, "exponent": 0.5})
    body = assert_error(r, 422, field="profile.coefficient")
    assert "20 N" in body["detail"]


def test_the_demonstrations_preview_fits_the_dmp(api: Api, therapist: dict[str, str]) -> None:
    p = api.patient(therapist, virtual_patient=VP)
    r = api.client.get(f"/api/v1/patients/{p['id']}/preview/demonstrations", headers=therapist)
    assert r.status_code == 200 and r.json() == {"count": 0, "demonstrations": [], "dmp": None}
    api.record(therapist, p["id"], count=3)
    body = api.client.get(f"/api/v1/patients/{p['id']}/preview/demonstrations", headers=therapist).json()
    assert body["count"] == 3 and len(body["demonstrations"]) == 3
    goal = np.mean([d["x_m"][-1] for d in body["demonstrations"]], axis=0)
    np.testing.assert_allclose(body["dmp"]["x_m"][-1], goal, atol=5e-3)  # a DMP reaches its goal
    np.testing.assert_allclose(
        body["dmp"]["x_m"][0], np.mean([d["x_m"][0] for d in body["demonstrations"]], axis=0), atol=1e-4
    )


def test_previews_and_streams_of_another_therapists_patient_are_not_found(api: Api) -> None:
    _, mine = api.therapist()
    _, theirs = api.therapist()
    p, rx = setup_patient(api, mine)
    r = preview(api, theirs, p["id"], "assistive", {"kind": "constant", "magnitude_n": 1.0})
    assert_error(r, 404)
    assert_error(api.client.get(f"/api/v1/patients/{p['id']}/preview/demonstrations", headers=theirs), 404)
    s = api.start_session(mine, p["id"], rx["id"], pace="fast", iterations=1)
    assert_error(api.client.get(f"/api/v1/sessions/{s['id']}/live", headers=theirs), 404)
    assert_error(api.client.get(f"/api/v1/sessions/{s['id']}/live"), 401)
    api.wait(mine, s["id"])


# -- the dashboard and the live routes ----------------------------------------------------------


def test_the_dashboard_is_served_with_its_assets(api: Api) -> None:
    import plotly

    c = api.client
    r = c.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert '<script type="module" src="/static/js/app.js">' in r.text
    csp = r.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "connect-src 'self'" in csp and "object-src 'none'" in csp
    for path, kind in (
        ("/static/js/app.js", "javascript"),
        ("/static/js/live.js", "javascript"),
        ("/static/style.css", "css"),
    ):
        r = c.get(path)
        assert r.status_code == 200 and kind in r.headers["content-type"], path
    for bad in ("/static/../server/app.py", "/static/%2e%2e/server/app.py", "/static/nope.js"):
        assert_error(c.get(bad), 404)
    r = c.get("/vendor/plotly.min.js")
    assert r.status_code == 200
    assert r.content == (Path(plotly.__file__).parent / "package_data" / "plotly.min.js").read_bytes()


def test_the_live_routes_need_a_login(api: Api, therapist: dict[str, str]) -> None:
    assert_error(api.client.get("/api/v1/live/config"), 401)
    cfg = api.client.get("/api/v1/live/config", headers=therapist).json()
    assert cfg == {
        "viser": {"enabled": False, "port": None},
        "stream_hz": 30.0,
        "rest_s": REST_S,
        "control_hz": 1000.0,
    }
    assert_error(api.client.get("/api/v1/live/loop", headers=therapist), 403)
