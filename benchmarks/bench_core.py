"""Performance figures of the numerical core (``phri bench``; also ``python -m benchmarks.bench_core``).

Prints, with no assertions (the targets of issue 2 beside each figure):

(a) simulated seconds per wall second of a whole session at 1 kHz, per method, in 1-D and 2-D
    (target >= 1000x). A session is what :func:`controller.reproduce.run_session` runs: learner
    init (the DMP fit of the demonstrations), every iteration's plan, simulation and update. The
    figure is the best of five runs (what the code can do; a shared machine's other jobs only
    slow it), the median and the first run beside it (later runs find what the process
    remembers of grids and systems, as a study's sessions do); and, as a reference run in the
    same process, each session's wall time over ``fixed-impedance``'s on the same scenario (the
    simulated robot and patient alone: what every method pays). The target is for the papers'
    scenarios; the rows with a changing tempo (``best``'s phase tracker, a loop of 100 updates per
    simulated second in Python) are shown beside them against the same 1000x, without a target.
(b) DMP fit + 10 s rollout at 1 kHz, ours (:mod:`controller.dmp`) against the ``movement-primitives``
    package (``movement_primitives.dmp.DMP``: ``imitate`` then ``open_loop``, its default
    integrator) on the same demonstration, same gains (alpha 25, beta 6.25, phase down to 1 %),
    same number of weights, in the same process: both times, the ratio (target >= 20x) and both
    reproduction errors (RMS distance of the 1 kHz rollout from the demonstrated path; ours must
    be no worse). Once with the demonstration at 100 Hz (as ``record_demonstrations`` records it)
    and once at 1 kHz. Ours runs cold: every cache it keeps between calls (the basis on a grid,
    the smoothing matrices, the discretised system) is emptied before each run, as for a new
    demonstration; the warm time (a second fit on the same grids, as a session's iterations
    are) is printed beside.
(c) one learner update (``Learner.update``) per method, after the first and after the last
    iteration of a session (target <= 1 ms); the plan time is printed beside it.

Every other time is the median of several repeats of ``time.perf_counter``; (b) alternates the
two implementations so a busy machine slows both alike.
"""

from __future__ import annotations

import functools
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["main", "session_speed", "dmp_against_movement_primitives", "update_times"]


def _median_time(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _sessions() -> list[tuple[str, str, dict[str, Any]]]:
    """(label, method, scenario): 1-D ilc case 2 and dmp case a, 2-D dmp case c; best with a changing tempo."""
    from controller.reproduce import DMP_METHODS, ILC_METHODS, dmp_scenario, ilc_scenario

    out = []
    for m in ILC_METHODS:
        out.append(("1-D ilc case 2 (1 s iterations)", m, ilc_scenario("case2", m)))
    for m in DMP_METHODS:
        out.append(("1-D dmp case a (10 s iterations)", m, dmp_scenario("a", m)))
    for m in DMP_METHODS:
        out.append(("2-D dmp case c (10 s iterations)", m, dmp_scenario("c", m)))
    # the product's learner when the patient's tempo changes (its phase tracker runs at 100 Hz),
    # beside the simulated robot and patient alone on the same scenario
    for m in ("fixed-impedance", "best"):
        out.append(("1-D ilc case 2, tempo +-20 %", m, ilc_scenario("case2", m, speed_variation=0.2)))
    for m in ("fixed-impedance", "best"):
        out.append(("2-D dmp case c, tempo +-20 %", m, dmp_scenario("c", m, speed_variation=0.2)))
    return out


def session_speed(repeats: int = 5) -> list[dict[str, Any]]:
    """(a) simulated s / wall s of whole sessions: the best of ``repeats`` (``speed``) and their
    median (``speed_median``); ``vs_fixed`` is the best wall time over fixed-impedance's on the
    same scenario."""
    from controller.reproduce import run_session

    rows = []
    for label, method, sc in _sessions():
        walls, sim = [], 0.0
        for _ in range(repeats):
            t0 = time.perf_counter()
            summary, _, _ = run_session(sc)
            walls.append(time.perf_counter() - t0)
            sim = summary["simulated_s"]
        rows.append({"session": label, "method": method, "iterations": sc["iterations"], "simulated_s": sim,
                     "wall_s": min(walls), "speed": sim / min(walls), "speed_median": sim / statistics.median(walls),
                     "speed_first": sim / walls[0]})
    fixed = {r["session"]: r["wall_s"] for r in rows if r["method"] == "fixed-impedance"}
    for r in rows:
        r["vs_fixed"] = r["wall_s"] / fixed[r["session"]] if r["session"] in fixed else None
    return rows


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    n = min(a.shape[0], b.shape[0])
    return float(np.sqrt(np.mean(np.sum((a[:n] - b[:n]) ** 2, axis=1))))


def dmp_against_movement_primitives(repeats: int = 5, n_basis: int = 30) -> list[dict[str, Any]]:
    """(b) fit + 10 s rollout at 1 kHz, ours vs movement_primitives, on the dmp study's 2-D path."""
    import scipy.interpolate

    from controller import dmp as ours
    from controller.reproduce import irregular_path

    try:
        from movement_primitives.dmp import DMP
    except ImportError:  # a dev dependency
        return []
    t_path, x_path = irregular_path(2)
    path = scipy.interpolate.CubicSpline(t_path, x_path, axis=0)
    t_out = np.arange(0.0, 10.0 + 5e-4, 1e-3)  # the rollout grid: 10 s at 1 kHz
    x_true = path(t_out)
    c = -np.log(0.01)  # movement_primitives' canonical system decays to 1 % at the end
    rows = []
    for rate in (100.0, 1000.0):
        t_demo = np.arange(0.0, 10.0 + 0.5 / rate, 1.0 / rate)
        x_demo = path(t_demo)

        def run_ours(t_demo=t_demo, x_demo=x_demo):
            model = ours.fit(t_demo, x_demo, n_basis=n_basis, alpha=25.0, beta=6.25, c=c, tau=10.0)
            return ours.rollout(model, t_out)


        def run_mp(t_demo=t_demo, x_demo=x_demo):
            dmp = DMP(n_dims=2, execution_time=10.0, dt=1e-3, n_weights_per_dim=n_basis, int_dt=1e-3)
            dmp.imitate(t_demo, x_demo)
            return dmp.open_loop()[1]

        _empty_caches()
        y_ours, y_mp = run_ours(), run_mp()  # warm-up (of the interpreter), and the reproductions
        t_o, t_w, t_m = [], [], []
        for _ in range(repeats):
            _empty_caches()
            t_o.append(_median_time(run_ours, 1))
            t_w.append(_median_time(run_ours, 1))
            t_m.append(_median_time(run_mp, 1))
        rows.append({"demo_rate_hz": rate, "n_basis": n_basis, "ours_s": statistics.median(t_o),
                     "ours_warm_s": statistics.median(t_w), "mp_s": statistics.median(t_m),
                     "ratio": statistics.median(t_m) / statistics.median(t_o),
                     "ours_error_m": _rms(y_ours, x_true), "mp_error_m": _rms(y_mp, x_true)})
    return rows


def _empty_caches() -> None:
    """Forget what :mod:`controller.dmp` and the modules it calls remember between calls."""
    from controller import dmp, lti, smoothing

    for cached in (dmp._forcing_basis_uniform, smoothing._matrices, smoothing._projection, lti.cached_foh, lti._tf_key):
        cached.cache_clear()


def update_times(repeats: int = 21) -> list[dict[str, Any]]:
    """(c) the learner update after the first and the last iteration of each bench session."""
    from controller.errors import SafetyLimitError
    from controller.hman import simulate_iteration
    from controller.learners import Measurement
    from controller.session import SessionRun

    rows = []
    for label, method, sc in _sessions():
        session = SessionRun(sc)
        row: dict[str, Any] = {"session": label, "method": method}
        while session.completed < session.total:
            last = session.completed == session.total - 1
            if session.completed in (0, session.total - 1):
                prep = session.prepare()
                res = simulate_iteration(session.scenario.robot, prep.inputs, prep.x0)
                meas = Measurement(res.time, res.position, res.force_measured, res.force_desired, res.reference,
                                   prep.plan.prescribed, False)
                state = session.state  # in memory, as the session updates it (learner_state() is its JSON copy)
                key = "last" if last else "first"
                learner, task = session.learner, session.task
                row[f"update_{key}_s"] = _median_time(functools.partial(learner.update, task, state, meas), repeats)
                row[f"plan_{key}_s"] = _median_time(functools.partial(learner.plan, task, state), repeats)
            try:
                session.run_iteration()
            except SafetyLimitError:  # the session gave up (p2p-ilc's reference drifts): time what it did
                break
        rows.append(row)
    return rows


def _ms(v: float | None) -> str:
    return "—" if v is None else f"{v * 1e3:8.3f}"


def main() -> int:
    """Print the three figures."""
    import os

    started = time.perf_counter()
    threads = {k: os.environ[k] for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS") if k in os.environ}
    print(f"cores {os.cpu_count()}, BLAS threads {threads or 'default'} (on a shared machine, OPENBLAS_NUM_THREADS=1 "
          "is faster)")
    print("(a) whole session at 1 kHz: simulated s per wall s, best of 5 (target >= 1000x), the median and the")
    print("    first run beside; 'vs fixed': wall time over fixed-impedance's on the same scenario (the simulation alone)")
    print(f"  {'session':34s} {'method':16s} {'iters':>5s} {'sim s':>7s} {'wall s':>8s} {'speed':>9s} "
          f"{'median':>9s} {'1st run':>9s} {'vs fixed':>8s}")
    for r in session_speed():
        tempo = "tempo" in r["session"]  # (beyond the papers' scenarios: no target)
        flag = "" if r["speed"] >= 1000 else ("  below 1000x (no target)" if tempo else "  < target")
        print(f"  {r['session']:34s} {r['method']:16s} {r['iterations']:5d} {r['simulated_s']:7.1f} "
              f"{r['wall_s']:8.4f} {r['speed']:8.0f}x {r['speed_median']:8.0f}x {r['speed_first']:8.0f}x "
              f"{r['vs_fixed']:7.2f}x{flag}")
    print("(b) DMP fit + 10 s rollout at 1 kHz, 2-D, ours vs movement_primitives (target >= 20x, error no worse)")
    rows = dmp_against_movement_primitives()
    if not rows:
        print("  movement_primitives is not installed (pip install movement-primitives)")
    for r in rows:
        flag = "" if r["ratio"] >= 20 and r["ours_error_m"] <= r["mp_error_m"] else "  < target"
        print(f"  demo at {r['demo_rate_hz']:5.0f} Hz, {r['n_basis']} weights/dim: ours {r['ours_s'] * 1e3:7.2f} ms cold "
              f"({r['ours_warm_s'] * 1e3:.2f} warm), movement_primitives {r['mp_s'] * 1e3:7.2f} ms, ratio "
              f"{r['ratio']:5.1f}x; reproduction RMS error ours {r['ours_error_m'] * 1e3:.4f} mm, "
              f"movement_primitives {r['mp_error_m'] * 1e3:.4f} mm{flag}")
    print("(c) learner update [ms] after the first / the last iteration (target <= 1 ms); plan [ms] beside")
    print(f"  {'session':34s} {'method':16s} {'update 1st':>10s} {'update last':>11s} {'plan 1st':>9s} {'plan last':>9s}")
    for r in update_times():
        worst = max((r[k] for k in ("update_first_s", "update_last_s") if r.get(k) is not None), default=0.0)
        flag = "" if worst <= 1e-3 else "  > target"
        print(f"  {r['session']:34s} {r['method']:16s} {_ms(r.get('update_first_s')):>10s} "
              f"{_ms(r.get('update_last_s')):>11s} {_ms(r.get('plan_first_s')):>9s} {_ms(r.get('plan_last_s')):>9s}{flag}")
    print(f"bench: {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
