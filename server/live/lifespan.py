"""The live domain's part of the app's lifespan (entered after the session runner starts).

* the :class:`~server.live.bus.StateBus`, subscribed to the runner's events;
* the :class:`~server.live.pacer.LivePacer` as the runner's ``"realtime"`` pace, with a pool of
  control-loop processes (as many as the runner has workers; started on first use);
* on SIGINT/SIGTERM, the live streams end at once (:func:`_drain_on_signals`), so a restart is
  not held up by open dashboards;
* viser on ``PHRI_VISER_HOST:PHRI_VISER_PORT`` exactly — start-up fails if that port is taken —
  and the thread that draws the bus into it (``PHRI_VISER_ENABLED=false`` leaves viser out).

Everything is on ``app.state.live`` (:class:`Live`). On exit: the scene thread and viser stop,
the runner's ``"realtime"`` pace goes back to what it was, and the loop processes close (a busy
one when the runner, shut down next, has stopped its iteration).
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool

from server.live.bus import StateBus
from server.live.config import LiveSettings
from server.live.loop import LoopPool
from server.live.pacer import LivePacer

log = logging.getLogger("phri.live")

DEFAULT_REST_S = 2.0


def rest_s(settings: Any) -> float:
    """The rest between realtime iterations: ``PHRI_REALTIME_REST_S`` when it is set, else
    :data:`DEFAULT_REST_S` (a patient rests between movements; the server's own default of 0 is for
    its stand-in pacer)."""
    if "realtime_rest_s" in settings.model_fields_set:
        return float(settings.realtime_rest_s)
    return DEFAULT_REST_S


@dataclass
class Live:
    settings: LiveSettings
    bus: StateBus
    pacer: LivePacer
    pool: LoopPool
    viser: Any | None = None
    scene: Any | None = None
    updater: Any | None = None


def _drain_on_signals(bus: StateBus) -> Callable[[], None]:
    """Chain a handler before uvicorn's on SIGINT/SIGTERM that ends the live streams; returns the undo.

    Uvicorn installs its handlers with ``signal.signal`` before the lifespan starts (main thread
    only); elsewhere (a TestClient's thread) there is nothing to chain and nothing is done.
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous: dict[int, Any] = {}

    def handler(sig: int, frame: Any) -> None:
        bus.draining.set()
        prev = previous.get(sig)
        if callable(prev):
            prev(sig, frame)

    for sig in (signal.SIGINT, signal.SIGTERM):
        prev = signal.getsignal(sig)
        if callable(prev):
            previous[sig] = prev
            signal.signal(sig, handler)

    def undo() -> None:
        for sig, prev in previous.items():
            if signal.getsignal(sig) is handler:
                signal.signal(sig, prev)

    return undo


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings = app.state.settings
    live_settings: LiveSettings = getattr(app.state, "live_settings", None) or LiveSettings()
    runner = app.state.runner
    bus = StateBus()
    pool = LoopPool(
        size=settings.runner_workers,
        spin_s=live_settings.live_spin_s,
        max_lag_s=live_settings.live_max_lag_s,
        priority=live_settings.live_priority,
    )
    pacer = LivePacer(bus, pool, rest_s=rest_s(settings))
    live = Live(live_settings, bus, pacer, pool)
    unsubscribe = runner.subscribe(bus.on_event)
    undo_signals = _drain_on_signals(bus)
    previous = runner.pacers.get("realtime")
    runner.pacers["realtime"] = pacer
    if live_settings.live_prewarm:
        pool.prewarm()
    try:
        if live_settings.viser_enabled:
            from server.live.scene import HmanScene, SceneUpdater, start_viser

            live.viser = await run_in_threadpool(start_viser, settings.viser_host, settings.viser_port)
            live.scene = HmanScene(live.viser)
            live.updater = SceneUpdater(live.scene, bus, live_settings.viser_hz)
            live.updater.start()
            log.info("3D view (viser) on http://%s:%s/", settings.viser_host, settings.viser_port)
        app.state.live = live
        yield
    finally:
        bus.draining.set()
        undo_signals()
        app.state.live = None
        if live.updater is not None:
            live.updater.stop()
        if live.viser is not None:
            await run_in_threadpool(live.viser.stop)
        if previous is not None:
            runner.pacers["realtime"] = previous
        unsubscribe()
        pool.close()
