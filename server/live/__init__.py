"""Live sessions: the paced 1 kHz control loop, the state bus, the viser 3D view and the dashboard stream.

::

    runner thread (phri-session-N)                    control-loop process (phri-control-loop)
      LivePacer.run_iteration ── stepper inputs ──▶    run_paced: IterationStepper.step() at 1 kHz
           │  ◀── finished stepper + LoopStats ──      against absolute deadlines
           │  ◀── latest tick, 100 Hz trace rows ──    (shared memory, seqlock)
           ▼
      StateBus (latest state wins) ──▶ SceneUpdater thread ──▶ viser (≤ 60 Hz, fixed nodes)
                                   └─▶ SSE stream per client (fixed rate, superseded frames dropped)

* :mod:`server.live.loop` — the paced loop and the process it runs in (no web, no database).
* :mod:`server.live.bus` — what is happening now, per session; the runner's events feed it.
* :mod:`server.live.pacer` — the runner's ``"realtime"`` pace: rest, plan, pace, learn.
* :mod:`server.live.scene` — the viser scene: plate, rails, handle, paths, force arrows, labels.
* :mod:`server.live.stream` — the dashboard's Server-Sent Events.
* :mod:`server.live.preview` — the dashboard's previews (a force law over the movement, the DMP
  of the demonstrations), computed by the numerical core.
* :mod:`server.live.router` — ``/api/v1`` routes and the static dashboard (``web/``) at ``/``.
* :mod:`server.live.lifespan` — starts the bus, the pacer and viser with the app.

Why a process for the loop: the GIL. A thread of the server process waits for the GIL whenever
another thread runs Python (a request's JSON, a PDF report, viser's serialisation); measured
here, such a thread made a 1 kHz loop in the same process miss most deadlines by 3–40 ms even
with ``sys.setswitchinterval(5e-4)``. The loop's own process never waits on the server.
"""
