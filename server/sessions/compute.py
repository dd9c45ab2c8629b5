"""The simulation runs in worker processes, so it never competes with the web server for the GIL.

A session's numerics are CPU-bound Python and numpy; in the server's own process they starved the
request threads (reads at 100 requests/s went from a 10 ms to a 420 ms p99 while a fast session
ran) and the requests starved the simulation. Here each iteration is one task for a process pool
(``spawn``): the worker rebuilds ``SessionRun(scenario, learner_state=state)`` — which the core
guarantees resumes exactly — runs one iteration and returns the record and the new state. The
parent's runner thread only persists and publishes.

:class:`PooledSessionRun` has the interface of ``controller.session.SessionRun`` that the runner
and its pacers use, so pacing strategies work unchanged on either.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

log = logging.getLogger("phri.runner")

# -- in the worker process ---------------------------------------------------------------------


def _init_worker(nice: int) -> None:
    if nice:
        try:
            os.nice(nice)  # the web server's requests go first when the CPUs are busy
        except OSError:
            pass
    _warm_up()


def _warm_up() -> None:
    import controller.session  # noqa: F401  (numpy, scipy and the learners, imported once)


def _error(exc: BaseException) -> tuple[str, str, str, str]:
    # The core's errors take (field, message); carry them as plain values across the process boundary.
    return ("error", type(exc).__name__, getattr(exc, "field", ""), getattr(exc, "message", str(exc)))


def _open(scenario: dict[str, Any], state: dict[str, Any] | None) -> tuple[Any, ...]:
    from controller.errors import ControllerError
    from controller.session import SessionRun

    try:
        run = SessionRun(scenario, learner_state=state)
    except ControllerError as exc:
        return _error(exc)
    return ("ok", run.total, run.completed, run.learner_state())


def _iterate(scenario: dict[str, Any], state: dict[str, Any], halts: int) -> tuple[Any, ...]:
    from controller.errors import ControllerError
    from controller.session import SessionRun

    try:
        run = SessionRun(scenario, learner_state=state)
        # The core counts consecutive safety halts on the run object (a retry draws a new movement,
        # the third halt in a row ends the session); carry the count across rebuilt runs.
        run.consecutive_halts = halts  # type: ignore[attr-defined]
        record = run.run_iteration()
    except ControllerError as exc:
        return _error(exc)
    return ("ok", record, run.learner_state(), run.completed, getattr(run, "consecutive_halts", 0))


def _learned(scenario: dict[str, Any], state: dict[str, Any]) -> tuple[Any, ...]:
    from controller.errors import ControllerError
    from controller.session import SessionRun

    try:
        return ("ok", SessionRun(scenario, learner_state=state).learned_trajectory())
    except ControllerError as exc:
        return _error(exc)


# -- in the server process ---------------------------------------------------------------------


def _unwrap(result: tuple[Any, ...]) -> tuple[Any, ...]:
    if result[0] == "error":
        import controller.errors as errors

        _, name, field, message = result
        cls = getattr(errors, name, errors.InputError)
        raise cls(field, message)
    return result[1:]


class ComputePool:
    """A lazily started ``spawn`` process pool, rebuilt if a worker dies."""

    def __init__(self, workers: int, *, nice: int = 0) -> None:
        self.workers = workers
        self.nice = nice
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self._closed = False

    def _get(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._closed:
                raise RuntimeError("the compute pool is shut down")
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    max_workers=self.workers,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_worker,
                    initargs=(self.nice,),
                )
            return self._pool

    def start(self) -> None:
        """Start the workers in the background (their imports take a moment)."""
        self._get().submit(_warm_up)

    def call(self, fn: Any, *args: Any) -> tuple[Any, ...]:
        pool = self._get()
        try:
            fut: Future[tuple[Any, ...]] = pool.submit(fn, *args)
            return _unwrap(fut.result())
        except BrokenProcessPool:
            log.error("a simulation worker process died; starting new ones")
            with self._lock:
                if self._pool is pool:
                    self._pool = None
            pool.shutdown(wait=False, cancel_futures=True)
            raise

    def shutdown(self) -> None:
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)


class PooledSessionRun:
    """``SessionRun``'s interface, each step computed in the pool."""

    def __init__(
        self, pool: ComputePool, scenario: dict[str, Any], learner_state: dict[str, Any] | None
    ) -> None:
        self._pool = pool
        self._scenario = scenario
        self.total, self.completed, self._state = pool.call(_open, scenario, learner_state)
        self.consecutive_halts = 0

    def run_iteration(self) -> dict[str, Any]:
        record, self._state, self.completed, self.consecutive_halts = self._pool.call(
            _iterate, self._scenario, self._state, self.consecutive_halts
        )
        return record

    def learner_state(self) -> dict[str, Any]:
        return self._state

    def learned_trajectory(self) -> dict[str, Any]:
        (learned,) = self._pool.call(_learned, self._scenario, self._state)
        return learned


def pooled_run_factory(pool: ComputePool) -> Any:
    def factory(scenario: dict[str, Any], learner_state: dict[str, Any] | None) -> PooledSessionRun:
        return PooledSessionRun(pool, scenario, learner_state)

    return factory
