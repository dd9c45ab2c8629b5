"""Simulated H-MAN: Cartesian plant, low-level impedance controller, safety supervisor.

Notation (ilc-prescribed-force §II–III, dmp-trajectory-learning §II-A):

=======  ===============================================  ==========
symbol   meaning                                          unit
=======  ===============================================  ==========
m        handle mass (Eq. (2))                            kg
c        viscous damping of the plant                     N s/m
g        bias force (gravity/friction) of the plant       N
k_d      impedance stiffness per unit mass (Eq. (12))     1/s^2
c_d      impedance damping per unit mass (Eq. (12))       1/s
K_h      patient arm stiffness, ``f_h = -K_h (x - x_h)``  N/m
e        tracking error ``x - x_r`` (Eq. (13))            m
f_e      force error ``f_h - f_d`` (Eq. (16))             N
=======  ===============================================  ==========

Plant (Eq. (2)): ``m x'' + c x' + g = f + f_h``. Controller (Eqs. (10)–(12)):
``f = m x_r'' + c x_r' + g - f_d + c e' - m c_d e' - m k_d e``. Closing the loop gives the
impedance error dynamics of Eq. (15): ``e'' + c_d e' + k_d e = f_e / m``.

With the arm a spring about the intended path ``x_h`` (Eq. (8)) plus a tremor force, the
closed loop is linear: with state ``s = [x, x']``,

    x'' = -c_d x' - (k_d I + K_h/m) x + u,
    u   = x_r'' + c_d x_r' + k_d x_r + (K_h x_h + f_tremor - f_d) / m.

The simulator discretises this continuous loop *exactly* at the control rate with a
first-order hold on ``u`` (augmented matrix exponential), so the simulated 1 kHz samples are
the continuous impedance loop of the papers' simulation studies, not a forward-Euler
approximation (with ``c_d = 2000 1/s`` forward Euler at 1 ms is at its stability limit).
A whole iteration is one vectorised pass (IIR filters, ``scipy.signal.lfilter``);
:class:`IterationStepper` advances the very same recursion one tick at a time for paced,
stoppable sessions.

Safety supervisor: the handle must stay on the 342 mm x 330 mm plate, move slower than
``max_speed_m_s`` and the handle force must not exceed ``max_force_n`` (20 N, the H-MAN's
static handle force) for longer than ``force_window_s``. A violation, or a stop request,
**halts** the robot within one tick: the reference freezes at the handle's position, the
prescribed force goes to zero and the controller switches to a soft critically damped hold.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from controller.errors import InputError, ShapeError
from controller.lti import Discrete, discretize, propagate

__all__ = [
    "WORKSPACE_M",
    "RobotParams",
    "IterationResult",
    "IterationInputs",
    "IterationStepper",
    "simulate_iteration",
    "clamp_to_workspace",
    "in_workspace",
]

#: H-MAN workspace in its frame [m]: x in [0, 0.342], y in [0, 0.330] (origin at a corner).
WORKSPACE_M = np.array([[0.0, 0.342], [0.0, 0.330]])
#: Margin the reference keeps from the plate's edges [m].
WORKSPACE_MARGIN_M = 0.001


@dataclass(frozen=True)
class RobotParams:
    """H-MAN model and low-level gains (defaults: ilc-prescribed-force §IV)."""

    mass_kg: float = 5.0
    damping_ns_per_m: float = 0.5
    bias_force_n: float = 50.0
    kd: float = 3000.0
    cd: float = 2000.0
    control_hz: float = 1000.0
    max_force_n: float = 20.0
    force_window_s: float = 0.05
    max_speed_m_s: float = 1.5
    hold_omega_rad_s: float = 15.0

    def __post_init__(self) -> None:
        for name in ("mass_kg", "kd", "cd", "control_hz", "max_force_n", "max_speed_m_s", "hold_omega_rad_s"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"robot.{name}", f"must be a positive number, got {v!r}")
        for name in ("damping_ns_per_m", "bias_force_n", "force_window_s"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise InputError(f"robot.{name}", f"must be a finite number >= 0, got {v!r}")
        if self.control_hz > 20000:
            raise InputError("robot.control_hz", "must be at most 20 kHz")

    @property
    def dt(self) -> float:
        return 1.0 / self.control_hz


def in_workspace(x: NDArray[np.float64]) -> NDArray[np.bool_]:
    """True where a position (n_steps, n_dims) lies on the plate."""
    lo = WORKSPACE_M[: x.shape[1], 0]
    hi = WORKSPACE_M[: x.shape[1], 1]
    return np.all((x >= lo - 1e-12) & (x <= hi + 1e-12), axis=1)


def clamp_to_workspace(x: NDArray[np.float64], margin: float = WORKSPACE_MARGIN_M) -> NDArray[np.float64]:
    """Clip positions (n_steps, n_dims) to the plate less a margin [m]."""
    lo = WORKSPACE_M[: x.shape[1], 0] + margin
    hi = WORKSPACE_M[: x.shape[1], 1] - margin
    return np.clip(x, lo, hi)


@dataclass(frozen=True)
class IterationInputs:
    """Everything one iteration needs, sampled at the control rate.

    ``x_r, v_r, a_r`` is the planned reference [m, m/s, m/s^2]; ``f_d`` the prescribed force [N];
    ``x_h`` the patient's intended path [m] and ``f_tremor`` the tremor force [N] (hidden from the
    learner); ``noise`` the force-sensor noise [N]. All shape (n_steps, n_dims); ``t`` (n_steps,) [s].
    """

    t: NDArray[np.float64]
    x_r: NDArray[np.float64]
    v_r: NDArray[np.float64]
    a_r: NDArray[np.float64]
    f_d: NDArray[np.float64]
    x_h: NDArray[np.float64]
    f_tremor: NDArray[np.float64]
    noise: NDArray[np.float64]
    stiffness: NDArray[np.float64]

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        if self.t.ndim != 1 or n < 2:
            raise ShapeError("t", "must be a 1-D time grid with at least 2 samples")
        d = self.x_r.shape[1] if self.x_r.ndim == 2 else -1
        for name in ("x_r", "v_r", "a_r", "f_d", "x_h", "f_tremor", "noise"):
            a = getattr(self, name)
            if a.shape != (n, d):
                raise ShapeError(name, f"must have shape ({n}, {d}), got {a.shape}")
            # one pass: a sum of finite samples is finite (unless it overflows, then look closer)
            if not np.isfinite(np.add.reduce(a, axis=None)) and not np.all(np.isfinite(a)):
                raise InputError(name, "must be finite")
        if self.stiffness.shape != (d, d):
            raise ShapeError("stiffness", f"must be {d}x{d}, got {self.stiffness.shape}")

    @property
    def n_dims(self) -> int:
        return int(self.x_r.shape[1])


@dataclass(frozen=True)
class IterationResult:
    """What one iteration did, sampled at the control rate (python-control style results).

    The learner sees ``time``, ``position`` and ``force_measured`` (and what it planned:
    ``reference``, ``force_desired``). ``force_true`` and ``intended`` are known only to the
    simulation (for the true force error and the reports).
    """

    time: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    reference: NDArray[np.float64]
    force_desired: NDArray[np.float64]
    force_measured: NDArray[np.float64]
    force_true: NDArray[np.float64]
    intended: NDArray[np.float64]
    command: NDArray[np.float64]
    stopped: bool = False
    stop_reason: str | None = None
    stop_index: int | None = None
    extras: dict = field(default_factory=dict)

    @property
    def force_error(self) -> NDArray[np.float64]:
        """Measured ``f_e = f_h - f_d`` [N] (Eq. (16))."""
        return self.force_measured - self.force_desired

    @property
    def true_force_error(self) -> NDArray[np.float64]:
        return self.force_true - self.force_desired


# ---------------------------------------------------------------------------------------------
# Exact discretisation of the closed loop


def _closed_loop(
    kd: float, cd: float, stiffness: NDArray[np.float64], mass: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    n = stiffness.shape[0]
    eye = np.eye(n)
    a = np.zeros((2 * n, 2 * n))
    a[:n, n:] = eye
    a[n:, :n] = -(kd * eye + stiffness / mass)  # -(k_d I + K_h/m)
    a[n:, n:] = -cd * eye  # -c_d I
    b = np.zeros((2 * n, n))
    b[n:, :] = eye
    return a, b


def _discrete(kd: float, cd: float, stiffness: NDArray[np.float64], mass: float, dt: float) -> Discrete:
    """The FOH-discretised closed loop, cached per robot and arm."""
    return _discrete_cached(float(kd), float(cd), stiffness.shape[0], stiffness.astype(float).tobytes(), float(mass), float(dt))


@functools.lru_cache(maxsize=64)
def _discrete_cached(kd: float, cd: float, n: int, stiffness: bytes, mass: float, dt: float) -> Discrete:
    a, b = _closed_loop(kd, cd, np.frombuffer(stiffness).reshape(n, n), mass)
    return discretize(a, b, dt)


def _input(inp: IterationInputs, robot: RobotParams, kd: float, cd: float) -> NDArray[np.float64]:
    # u = x_r'' + c_d x_r' + k_d x_r + (K_h x_h + f_tremor - f_d)/m
    return (
        inp.a_r
        + cd * inp.v_r
        + kd * inp.x_r
        + (inp.x_h @ inp.stiffness.T + inp.f_tremor - inp.f_d) / robot.mass_kg
    )


def _forces(inp: IterationInputs, x: NDArray[np.float64], sl: slice = slice(None)):
    f_true = -(x - inp.x_h[sl]) @ inp.stiffness.T + inp.f_tremor[sl]  # f_h = -K_h (x - x_h) + tremor
    return f_true, f_true + inp.noise[sl]


def _command(robot: RobotParams, kd, cd, x, v, x_r, v_r, a_r, f_d):
    # f = m x_r'' + c x_r' + g - f_d + (c - m c_d) e' - m k_d e   (Eqs. (10)-(12))
    m, c = robot.mass_kg, robot.damping_ns_per_m
    e, de = x - x_r, v - v_r
    return m * a_r + c * v_r + robot.bias_force_n - f_d + (c - m * cd) * de - m * kd * e


def _violation(robot: RobotParams, x, v, f_true) -> tuple[int | None, str | None]:
    """First sample index that breaks the safety envelope, and why."""
    n = x.shape[0]
    bad_ws = ~in_workspace(x)
    bad_speed = np.einsum("ij,ij->i", v, v) > robot.max_speed_m_s**2
    over = np.einsum("ij,ij->i", f_true, f_true) > robot.max_force_n**2
    window = max(1, int(round(robot.force_window_s * robot.control_hz)))
    bad_force = np.zeros(n, dtype=bool)
    if over.any():
        run = np.convolve(over.astype(int), np.ones(window, dtype=int), mode="full")[:n]
        bad_force = run >= window
    first = None
    reason = None
    for name, mask in (("workspace", bad_ws), ("speed", bad_speed), ("force", bad_force)):
        if mask.any():
            k = int(np.argmax(mask))
            if first is None or k < first:
                first, reason = k, name
    return first, reason


def _hold_inputs(inp: IterationInputs, start: int, x_freeze: NDArray[np.float64]) -> IterationInputs:
    """Inputs of a halted robot from sample ``start`` on: frozen reference, no prescribed force."""
    n = inp.t.shape[0] - start
    zeros = np.zeros((n, inp.n_dims))
    return replace(
        inp,
        t=inp.t[start:],
        x_r=np.repeat(x_freeze[None, :], n, axis=0),
        v_r=zeros,
        a_r=zeros,
        f_d=zeros,
        x_h=inp.x_h[start:],
        f_tremor=inp.f_tremor[start:],
        noise=inp.noise[start:],
    )


def _gains(robot: RobotParams, hold: bool) -> tuple[float, float]:
    if hold:
        w = robot.hold_omega_rad_s
        return w * w, 2.2 * w  # a soft, slightly over-damped hold
    return robot.kd, robot.cd


def _run_segment(robot, inp: IterationInputs, s0, hold: bool):
    kd, cd = _gains(robot, hold)
    return propagate(_discrete(kd, cd, inp.stiffness, robot.mass_kg, robot.dt), s0, _input(inp, robot, kd, cd))


def simulate_iteration(
    robot: RobotParams,
    inp: IterationInputs,
    x0: NDArray[np.float64],
    v0: NDArray[np.float64] | None = None,
    *,
    stop_at: int | None = None,
    hold_s: float = 0.3,
) -> IterationResult:
    """Run one whole iteration as fast as possible (vectorised).

    Parameters
    ----------
    robot : RobotParams
    inp : IterationInputs — the plan, the patient and the sensor noise, shape (n_steps, n_dims).
    x0, v0 : shape (n_dims,) — handle position [m] and velocity [m/s] at t = 0.
    stop_at : sample index at which a stop is requested (tests, scripted stops), or None.
    hold_s : how long a halted robot is simulated after a stop [s]; the result ends there.

    Returns
    -------
    IterationResult
    """
    n = inp.n_dims
    x0 = np.asarray(x0, dtype=float).reshape(n)
    v0 = np.zeros(n) if v0 is None else np.asarray(v0, dtype=float).reshape(n)
    s = _run_segment(robot, inp, np.concatenate([x0, v0]), hold=False)
    x, v = s[:, :n], s[:, n:]
    f_true = _forces(inp, x)[0]
    k_stop, reason = _violation(robot, x, v, f_true)
    if stop_at is not None and (k_stop is None or stop_at < k_stop):
        k_stop, reason = int(stop_at), "stop"
    kd, cd = _gains(robot, False)
    if k_stop is None:
        f_true, f_meas = f_true, f_true + inp.noise
        cmd = _command(robot, kd, cd, x, v, inp.x_r, inp.v_r, inp.a_r, inp.f_d)
        return IterationResult(inp.t, x, v, inp.x_r, inp.f_d, f_meas, f_true, inp.x_h, cmd)
    # Halt, as the stepper does: the step out of tick k_stop already runs the hold, with the
    # reference frozen where the handle is at k_stop and no prescribed force.
    n_all = inp.t.shape[0]
    k0 = k_stop
    if k0 >= n_all - 1:  # the request came on the last tick: only that tick's command changes
        ref = inp.x_r.copy()
        f_d = inp.f_d.copy()
        ref[-1], f_d[-1] = x[-1], 0.0
        f_true, f_meas = _forces(inp, x)
        cmd = _command(robot, kd, cd, x, v, ref, inp.v_r, inp.a_r, f_d)
        return IterationResult(inp.t, x, v, ref, f_d, f_meas, f_true, inp.x_h, cmd,
                               stopped=True, stop_reason=reason, stop_index=k_stop)
    end = min(n_all, k0 + 1 + max(2, int(round(hold_s * robot.control_hz))))
    hold_inp = _hold_inputs(inp, k0, x[k0])
    hold_inp = replace(
        hold_inp,
        **{k: getattr(hold_inp, k)[: end - k0] for k in ("t", "x_r", "v_r", "a_r", "f_d", "x_h", "f_tremor", "noise")},
    )
    sh = _run_segment(robot, hold_inp, s[k0], hold=True)
    x = np.concatenate([x[:k0], sh[:, :n]])
    v = np.concatenate([v[:k0], sh[:, n:]])
    # logs: tick k_stop still shows what was planned for it; the hold shows from k_stop + 1
    ref = np.concatenate([inp.x_r[: k0 + 1], hold_inp.x_r[1:]])
    f_d = np.concatenate([inp.f_d[: k0 + 1], hold_inp.f_d[1:]])
    sl = slice(0, end)
    f_true, f_meas = _forces(inp, x, sl)
    hk, hc = _gains(robot, True)
    cmd = np.concatenate(
        [
            _command(robot, kd, cd, x[: k0 + 1], v[: k0 + 1], inp.x_r[: k0 + 1], inp.v_r[: k0 + 1],
                     inp.a_r[: k0 + 1], inp.f_d[: k0 + 1]),
            _command(robot, hk, hc, x[k0 + 1 :], v[k0 + 1 :], hold_inp.x_r[1:], hold_inp.v_r[1:],
                     hold_inp.a_r[1:], hold_inp.f_d[1:]),
        ]
    )
    return IterationResult(
        inp.t[sl], x, v, ref, f_d, f_meas, f_true, inp.x_h[sl], cmd,
        stopped=True, stop_reason=reason, stop_index=k_stop,
    )


class IterationStepper:
    """Advance one iteration tick by tick (paced sessions); the same recursion as the batch path.

    ``step()`` returns the tick's state; ``request_stop()`` halts the robot at the next tick
    (reference frozen at the handle, ``f_d = 0``, soft hold). The safety supervisor runs every tick.
    """

    def __init__(self, robot: RobotParams, inp: IterationInputs, x0, v0=None, *, hold_s: float = 0.3):
        self.robot = robot
        self.inp = inp
        n = inp.n_dims
        self.n = n
        v0 = np.zeros(n) if v0 is None else np.asarray(v0, dtype=float)
        self._s = np.concatenate([np.asarray(x0, dtype=float).reshape(n), v0.reshape(n)])
        self.k = 0
        self.n_steps = inp.t.shape[0]
        self._hold_s = hold_s
        kd, cd = robot.kd, robot.cd
        self._u = _input(inp, robot, kd, cd)
        self._mats = _discrete(kd, cd, inp.stiffness, robot.mass_kg, robot.dt)[:3]
        hk, hc = _gains(robot, True)
        self._hold_mats = _discrete(hk, hc, inp.stiffness, robot.mass_kg, robot.dt)[:3]
        self._stop_requested = False
        self.stop_index: int | None = None
        self.stop_reason: str | None = None
        self._hold_end: int | None = None
        self._freeze: NDArray[np.float64] | None = None
        self._over = 0
        self._window = max(1, int(round(robot.force_window_s * robot.control_hz)))
        self._log_x = np.empty((self.n_steps, n))
        self._log_v = np.empty((self.n_steps, n))
        self._log_r = np.empty((self.n_steps, n))
        self._log_fd = np.empty((self.n_steps, n))
        self._record(0)

    @property
    def halted(self) -> bool:
        return self._freeze is not None

    @property
    def done(self) -> bool:
        end = self._hold_end if self._hold_end is not None else self.n_steps
        return self.k >= end - 1

    def request_stop(self, reason: str = "stop") -> None:
        """Halt at the next tick; safe to call from another thread while :meth:`step` runs."""
        if not self._stop_requested:
            self.stop_reason = reason
            self._stop_requested = True

    def _ref(self, k: int):
        if self._freeze is not None:
            z = np.zeros(self.n)
            return self._freeze, z, z, z
        i = self.inp
        return i.x_r[k], i.v_r[k], i.a_r[k], i.f_d[k]

    def _record(self, k: int) -> None:
        x, v = self._s[: self.n], self._s[self.n :]
        self._log_x[k], self._log_v[k] = x, v
        r, _, _, fd = self._ref(k)
        self._log_r[k], self._log_fd[k] = r, fd
        # the handle force, once per tick: the supervisor and step() both use it
        f = -(self.inp.stiffness @ (x - self.inp.x_h[k])) + self.inp.f_tremor[k]
        self._f_true = f
        # safety supervisor
        if self._freeze is None and not self._stop_requested:
            self._over = self._over + 1 if float(f @ f) > self.robot.max_force_n**2 else 0
            reason = None
            if not in_workspace(x[None, :])[0]:
                reason = "workspace"
            elif float(v @ v) > self.robot.max_speed_m_s**2:
                reason = "speed"
            elif self._over >= self._window:
                reason = "force"
            if reason:
                self.request_stop(reason)

    def _u_hold(self, k: int) -> NDArray[np.float64]:
        hk, _ = _gains(self.robot, True)
        i = self.inp
        assert self._freeze is not None
        return hk * self._freeze + (i.stiffness @ i.x_h[k] + i.f_tremor[k]) / self.robot.mass_kg

    def step(self) -> dict:
        """Advance one control tick; returns ``{k, t, x, x_r, f_h, f_d, halted}``."""
        if self.done:
            raise InputError("stepper", "the iteration is over")
        k = self.k
        if self._stop_requested and self._freeze is None:
            # the tick the halt takes effect on is the stop index (as the batch path records it)
            self.stop_index = k
            self._freeze = self._s[: self.n].copy()
            self._hold_end = min(self.n_steps, k + 1 + max(2, int(round(self._hold_s * self.robot.control_hz))))
        if self._freeze is None:
            phi, g1, g2 = self._mats
            u0, u1 = self._u[k], self._u[k + 1]
        else:
            phi, g1, g2 = self._hold_mats
            u0, u1 = self._u_hold(k), self._u_hold(k + 1)
        self._s = phi @ self._s + g1 @ u0 + g2 @ (u1 - u0)
        self.k = k + 1
        self._record(self.k)
        x = self._s[: self.n]
        i = self.inp
        f_true = self._f_true
        return {
            "k": self.k,
            "t": float(i.t[self.k]),
            "x": x.copy(),
            "x_r": self._log_r[self.k].copy(),
            "f_h": f_true + i.noise[self.k],
            "f_d": self._log_fd[self.k].copy(),
            "halted": self.halted,
        }

    def result(self) -> IterationResult:
        end = self.k + 1
        i = self.inp
        sl = slice(0, end)
        x, v = self._log_x[sl], self._log_v[sl]
        f_true = -(x - i.x_h[sl]) @ i.stiffness.T + i.f_tremor[sl]
        return IterationResult(
            i.t[sl], x.copy(), v.copy(), self._log_r[sl].copy(), self._log_fd[sl].copy(),
            f_true + i.noise[sl], f_true, i.x_h[sl], np.zeros_like(x),
            stopped=self.halted or self._stop_requested, stop_reason=self.stop_reason, stop_index=self.stop_index,
        )
