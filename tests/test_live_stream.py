"""The dashboard's live channel (GET /sessions/{id}/live, Server-Sent Events) against a real uvicorn.

Oracles: the stream's contract (hello first, ticks at 20–60 Hz while the handle moves, the 100 Hz
trace rows of an iteration complete and in order, ``end`` with the final status); "latest state
wins" (a consumer slower than the producer gets the newest tick each time it reads, never a
queue); the open-stream count returns to zero when clients leave.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from server.live.bus import StateBus
from server.live.loop import RING_COLS
from server.live.stream import session_events
from server.live.testing import ADMIN, THERAPIST, ServerProcess

MOVE_S = 1.5


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    with ServerProcess(tmp_path_factory.mktemp("live-stream") / "data", viser=False, rest_s=0.5) as srv:
        srv.create_staff()
        yield srv


@pytest.fixture(scope="module")
def clinic(server: ServerProcess) -> dict[str, Any]:
    token = server.token(*THERAPIST)
    with server.client(token) as c:
        p = c.post(
            "/patients",
            json={
                "code": "S-1",
                "dims": 1,
                "virtual_patient": {
                    "stiffness_n_per_m": 120.0,
                    "speed_variation": 0.0,
                    "motion": {
                        "kind": "minimum_jerk",
                        "start_m": [0.03],
                        "goal_m": [0.3],
                        "duration_s": MOVE_S,
                    },
                },
            },
        ).json()
        rx = c.post(
            f"/patients/{p['id']}/prescriptions",
            json={
                "name": "assist",
                "mode": "assistive",
                "profile": {"kind": "sine", "amplitude_n": 5.0, "omega_rad_s": math.pi / 2},
            },
        ).json()
    return {"token": token, "patient": p, "rx": rx}


def start(
    server: ServerProcess, clinic: dict[str, Any], iterations: int, pace: str = "realtime"
) -> dict[str, Any]:
    with server.client(clinic["token"]) as c:
        r = c.post(
            "/sessions",
            json={
                "patient_id": clinic["patient"]["id"],
                "prescription_id": clinic["rx"]["id"],
                "method": "best",
                "iterations": iterations,
                "pace": pace,
                "seed": 5,
            },
        )
        assert r.status_code == 201, r.text
        return r.json()


def events(r: httpx.Response) -> Iterator[tuple[float, str, Any]]:
    """(arrival time, event, data) from an SSE response."""
    name, data = "message", []
    for line in r.iter_lines():
        if line == "":
            if data:
                yield time.monotonic(), name, json.loads("\n".join(data))
            name, data = "message", []
        elif line.startswith(":"):
            continue
        elif line.startswith("event:"):
            name = line[6:].strip()
        elif line.startswith("data:"):
            data.append(line[5:].lstrip())


def stream(server: ServerProcess, token: str, sid: int, timeout: float = 60.0) -> httpx.Response:
    return httpx.stream(
        "GET",
        f"{server.url}/api/v1/sessions/{sid}/live",
        headers={"Authorization": f"Bearer {token}"},
        timeout=httpx.Timeout(timeout, connect=5.0),
    )


def streams_open(server: ServerProcess) -> int:
    with server.client(server.token(*ADMIN)) as c:
        return int(c.get("/live/loop").json()["streams_open"])


def test_the_stream_follows_a_realtime_session_and_ends(
    server: ServerProcess, clinic: dict[str, Any]
) -> None:
    s = start(server, clinic, iterations=2)
    got: list[tuple[float, str, Any]] = []
    with stream(server, clinic["token"], s["id"]) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        for ev in events(r):
            got.append(ev)
            if ev[1] == "end":
                break
    names = [n for _, n, _ in got]
    assert names[0] == "hello" and names[-1] == "end" and got[-1][2] == {"status": "completed"}
    states = [d for _, n, d in got if n == "state"]
    assert states[-1]["status"] == "completed" and len(states[-1]["summaries"]) == 2
    assert {"moving", "resting"} <= {st["phase"] for st in states}
    ticks = [(t, d) for t, n, d in got if n == "tick"]
    for it in (1, 2):
        mine = [(t, d) for t, d in ticks if d["iteration"] == it]
        moving = [t for t, d in mine if d["tick"] and 0.05 < d["tick"]["t"] < MOVE_S - 0.05]
        rate = (len(moving) - 1) / (moving[-1] - moving[0])
        assert 20.0 <= rate <= 62.0, rate  # the dashboard's rate: >= 20 Hz, <= 60 Hz
        rows = [row for _, d in mine for row in d["rows"]]
        starts = [d["from"] for _, d in mine]
        counts = np.cumsum([0] + [len(d["rows"]) for _, d in mine])[:-1]
        assert starts == counts.tolist()  # each frame continues where the last ended
        t = np.asarray([row[0] for row in rows])
        assert len(rows) == int(MOVE_S * 100)  # the whole 100 Hz trace, nothing lost
        np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-6)
        assert all(row[2] <= 0.0 for row in rows)  # assistive: f_d against the motion


def test_a_slow_consumer_gets_the_newest_tick_not_a_backlog() -> None:
    bus = StateBus()

    class Ev:
        kind, session_id, patient_id, status, completed, total, record = "status", 1, 1, "running", 0, 1, None

    bus.on_event(Ev())
    t = np.linspace(0, 10, 10001)
    x = t[:, None] * 0.01
    bus.begin(1, 1, t, x, x, -np.ones((10001, 1)))
    z = np.zeros(1)

    async def produce(stop: asyncio.Event) -> None:
        k = 0
        while not stop.is_set():
            k += 10
            rows = np.zeros((1, RING_COLS))
            rows[0, 0] = k * 1e-3
            bus.ingest(
                1,
                {"k": k, "t": k * 1e-3, "halted": False, "late_s": 0.0, "x": z, "x_r": z, "f_h": z, "f_d": z},
                rows,
            )
            await asyncio.sleep(0.01)  # 100 Hz

    async def consume() -> list[tuple[int, int, int]]:
        async def db() -> dict[str, Any]:
            raise AssertionError("the bus has the session")

        stop = asyncio.Event()
        prod = asyncio.create_task(produce(stop))
        seen: list[tuple[int, int, int]] = []
        gen = session_events(bus, 1, hz=30.0, expires_at=time.time() + 60, db_state=db)
        async for ev in gen:
            if ev.event == "tick":
                d = json.loads(ev.raw_data)
                _, latest = bus.tick(1)
                seen.append((d["tick"]["k"], latest["k"], len(d["rows"])))
                await asyncio.sleep(0.25)  # a consumer 7x slower than the stream
                if len(seen) == 6:
                    break
        await gen.aclose()
        stop.set()
        await prod
        return seen

    seen = asyncio.run(consume())
    for sent, latest, n_rows in seen[1:]:
        assert latest - sent <= 20  # what it got was the newest tick (within a producer period or two)
        assert n_rows >= 15  # and the rows it missed in one frame: the trace is whole
    assert bus.streams_open == 0


def test_an_expired_token_ends_the_stream() -> None:
    bus = StateBus()

    async def db() -> dict[str, Any]:
        return {"status": "running", "completed": 0, "summaries": []}

    async def run() -> list[str]:
        return [
            ev.event async for ev in session_events(bus, 1, hz=30.0, expires_at=time.time() - 1, db_state=db)
        ]

    assert asyncio.run(run()) == ["hello", "expired"]


def test_the_stream_closes_when_the_client_leaves(server: ServerProcess, clinic: dict[str, Any]) -> None:
    s = start(server, clinic, iterations=2)
    for _ in range(2):
        with stream(server, clinic["token"], s["id"]) as r:
            for _, name, _ in events(r):
                if name == "tick":
                    break
    deadline = time.monotonic() + 5
    while streams_open(server) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert streams_open(server) == 0
    with server.client(clinic["token"]) as c:
        c.post(f"/sessions/{s['id']}/stop")


def test_after_a_restart_a_finished_session_streams_from_the_database(
    server: ServerProcess, clinic: dict[str, Any]
) -> None:
    s = start(server, clinic, iterations=2, pace="fast")
    with server.client(clinic["token"]) as c:
        deadline = time.monotonic() + 30
        while c.get(f"/sessions/{s['id']}").json()["status"] != "completed" and time.monotonic() < deadline:
            time.sleep(0.1)
    server.stop()
    server.start()
    with stream(server, clinic["token"], s["id"], timeout=20) as r:
        got = [(n, d) for _, n, d in events(r)]
    assert [n for n, _ in got] == ["hello", "state", "end"]
    st = got[1][1]
    assert st["status"] == "completed" and st["phase"] == "finished" and len(st["summaries"]) == 2
    assert got[2][1] == {"status": "completed"}


def test_no_stream_without_a_login(server: ServerProcess, clinic: dict[str, Any]) -> None:
    r = httpx.get(f"{server.url}/api/v1/sessions/1/live")
    assert r.status_code == 401 and r.json()["error"] == "unauthorized"
    r = httpx.get(f"{server.url}/api/v1/sessions/1/live", headers={"Authorization": "Bearer forged.token"})
    assert r.status_code == 401
    r = httpx.get(
        f"{server.url}/api/v1/sessions/999/live", headers={"Authorization": f"Bearer {clinic['token']}"}
    )
    assert r.status_code == 404 and r.json()["error"] == "not_found"
