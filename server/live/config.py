"""Settings of the live domain, read from ``PHRI_*`` environment variables.

The viser host and port, and the rest between the iterations of a realtime session, are the
server's settings (:class:`server.config.Settings`: ``PHRI_VISER_HOST``, ``PHRI_VISER_PORT``,
``PHRI_REALTIME_REST_S`` — when that one is not set, realtime sessions rest 2 s between
movements: :data:`server.live.lifespan.DEFAULT_REST_S`). These are the live domain's own:

==========================  =====================================================  =========
variable                    meaning                                                default
==========================  =====================================================  =========
``PHRI_VISER_ENABLED``      start the viser 3D view with the app                   ``true``
``PHRI_VISER_HZ``           scene updates per second (at most 60)                  ``30``
``PHRI_LIVE_STREAM_HZ``     dashboard stream frames per second (20–60)             ``30``
``PHRI_LIVE_SPIN_S``        the loop sleeps until this long before a deadline,     ``0.0001``
                            then spins on ``perf_counter``
``PHRI_LIVE_PRIORITY``      the loop process's scheduling: ``realtime``            ``realtime``
                            (SCHED_FIFO), ``high`` (nice −10) or ``normal``; falls
                            back to the next when the OS refuses
``PHRI_LIVE_PREWARM``       start a control-loop process with the app (otherwise   ``false``
                            it starts when a dashboard opens, or with the first
                            realtime session)
``PHRI_LIVE_MAX_LAG_S``     a tick later than this re-anchors the schedule        ``0.05``
                            (after a stall, no burst of catch-up ticks)
==========================  =====================================================  =========

Tests pass a :class:`LiveSettings` on ``app.state.live_settings`` before the lifespan runs.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class LiveSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PHRI_", extra="ignore", frozen=True)

    viser_enabled: bool = Field(default=True, description="Start the viser 3D view with the app.")
    viser_hz: float = Field(default=30.0, ge=1.0, le=60.0, description="Scene updates per second.")
    live_stream_hz: float = Field(
        default=30.0, ge=20.0, le=60.0, description="Dashboard stream frames per second."
    )
    live_spin_s: float = Field(
        default=0.0001, ge=0.0, le=0.002, description="Spin this long before each deadline [s]."
    )
    live_priority: Literal["realtime", "high", "normal"] = Field(
        default="realtime", description="Scheduling of the control-loop process (falls back if refused)."
    )
    live_prewarm: bool = Field(default=False, description="Start a control-loop process with the app.")
    live_max_lag_s: float = Field(
        default=0.05, ge=0.005, le=1.0, description="A lag beyond this re-anchors the schedule [s]."
    )
