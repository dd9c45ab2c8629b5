"""Online phase tracking: re-time the reference to the patient's tempo *during* a movement.

A patient who moves 20 % faster than last time is 20 % ahead of any reference planned on the
clock, and with a 100 N/m arm a few centimetres of lead is several newtons of force error: no
learning between iterations can fix a tempo that changes from one movement to the next.
The force sensor, however, tells where the patient wants to be *now*. With the arm a spring
about its intended path (ilc-prescribed-force Eq. (8)),

    x_h(t) ~= x(t) + K^-1 f_h(t),

and the learned intended path ``x_h^(phi)`` gives the phase at which that point lies. A
type-2 phase-locked loop (phase ``phi``, rate ``omega``) follows it:

    delta  = x_h^'(phi)^T (x~_h - x_h^(phi)) / (|x_h^'(phi)|^2 + eps)     phase error
    phi'   = omega + k_p delta,   omega' = k_i delta                      (k_p = 2 w_n, k_i = w_n^2)

updated every ``block`` control ticks from the block's mean (the 0.5 N sensor noise averages
down; ``eps`` keeps the phase coasting where the path is still, at its start and end, where its
error costs no force). The reference is ``x_r(phi(t))`` with ``v_r = x_r'(phi) omega`` and
``a_r = x_r''(phi) omega^2``, and the prescribed force is evaluated at the movement's own time
``phi T``. The loop acts at 100 Hz over a 1 kHz impedance loop, as a real robot's high-level
controller would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.hman import RobotParams, _closed_loop
from controller.lti import discretize

__all__ = ["TrackingConfig", "tracked_reference"]


@dataclass(frozen=True)
class TrackingConfig:
    #: PLL natural frequency [rad/s]; None scales it with the movement: 20 T^-0.8 (T in s), tuned
    #: with +-20 % tempo and 0.5 N noise on ilc §IV-B (T = 1 s: 20 rad/s) and dmp case c (T = 10 s: 3.2)
    omega_n_rad_s: float | None = None
    block: int = 10  # control ticks per phase update
    eps_frac: float = 0.1  # slope regulariser, a fraction of the path's peak slope


def _lerp_table(grid: NDArray[np.float64], table: NDArray[np.float64]):
    """``lookup(ph) -> rows``: ``table`` (n_p, k) interpolated linearly at phases ``ph`` (clipped to
    the grid), every column at once — by index arithmetic on a uniform grid, else ``np.interp``."""
    n_p = grid.shape[0]
    h = (grid[-1] - grid[0]) / (n_p - 1)
    if n_p >= 2 and float(np.max(np.abs(np.diff(grid) - h))) <= 1e-9 * h:
        g0, last = float(grid[0]), n_p - 2
        lower, upper = table[:-1], table[1:]

        def lookup(ph: NDArray[np.float64]) -> NDArray[np.float64]:
            pos = (ph - g0) / h
            i = np.clip(pos.astype(np.intp), 0, last)
            w = np.clip(pos - i, 0.0, 1.0)[:, None]
            return np.take(lower, i, axis=0) * (1.0 - w) + np.take(upper, i, axis=0) * w

        return lookup

    def lookup_any(ph: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.stack([np.interp(ph, grid, table[:, j]) for j in range(table.shape[1])], axis=1)

    return lookup_any


def _block_maps(phi: NDArray[np.float64], g1: NDArray[np.float64], g2: NDArray[np.float64], length: int, d: int):
    """The FOH recursion over one block of ``length`` steps as affine maps of its start state
    ``s_0`` and its ``length + 1`` inputs ``u`` (flattened): the end state, and the mean handle
    position over the block's ``length + 1`` samples (what the phase detector averages).

    ``s_{i+1} = Phi s_i + (G1 - G2) u_i + G2 u_{i+1}``; returns ``(A, G, Ms, Mu)`` with
    ``s_L = A s_0 + G u`` and ``mean_j x_j = Ms s_0 + Mu u``."""
    ns = phi.shape[0]
    a_s = np.eye(ns)  # d s_j / d s_0
    a_u = np.zeros((ns, (length + 1) * d))  # d s_j / d u
    sum_s, sum_u = a_s.copy(), a_u.copy()
    for i in range(length):
        step_u = phi @ a_u
        step_u[:, i * d : (i + 1) * d] += g1 - g2
        step_u[:, (i + 1) * d : (i + 2) * d] += g2
        a_s, a_u = phi @ a_s, step_u
        sum_s += a_s
        sum_u += a_u
    return a_s, a_u, sum_s[:d] / (length + 1), sum_u[:d] / (length + 1)


def tracked_reference(
    robot: RobotParams,
    phase_grid: NDArray[np.float64],
    x_ref: NDArray[np.float64],
    x_int: NDArray[np.float64],
    stiffness_est: NDArray[np.float64],
    duration_s: float,
    desired_force,
    t: NDArray[np.float64],
    x_h: NDArray[np.float64],
    f_tremor: NDArray[np.float64],
    noise: NDArray[np.float64],
    stiffness_true: NDArray[np.float64],
    x0: NDArray[np.float64],
    cfg: TrackingConfig = TrackingConfig(),
    *,
    force_of_phase: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
):
    """Run the phase-tracked iteration block by block; return the reference it produced.

    Parameters
    ----------
    phase_grid : (n_p,) phases in [0, 1]; x_ref, x_int : (n_p, d) the planned reference and the
        estimated intended path on that grid [m]; stiffness_est : (d, d) the learner's K^ [N/m];
        duration_s : the nominal movement time T [s]; desired_force(t_mov, x_r, v_r) -> (n, d) [N].
    t, x_h, f_tremor, noise : the patient's movement on the control grid (hidden from the tracker
        except through the simulated sensor); stiffness_true : the simulated arm; x0 : (d,) [m].
    force_of_phase : optional ``(phases, f_d)`` — when the law depends on the movement's time
        alone (read on the task's nominal path), f_d tabulated finely on phases, interpolated
        instead of calling ``desired_force`` every block.

    Returns
    -------
    x_r, v_r, a_r, f_d : (n_steps, d) arrays, and the phase estimate ``phi`` (n_steps,).

    Each block of ``cfg.block`` ticks is advanced by precomputed affine maps of the exact FOH
    recursion (its end state and the block's mean handle position), not tick by tick: the same
    numbers, without a Python loop per tick.
    """
    n, d = x_h.shape
    dt = robot.dt
    dxr = np.gradient(x_ref, phase_grid, axis=0)
    ddxr = np.gradient(dxr, phase_grid, axis=0)
    dxh = np.gradient(x_int, phase_grid, axis=0)
    eps = (cfg.eps_frac * float(np.max(np.linalg.norm(dxh, axis=1)))) ** 2 + 1e-12
    kinv = np.linalg.inv(stiffness_est)
    w_n = cfg.omega_n_rad_s if cfg.omega_n_rad_s is not None else 20.0 * duration_s**-0.8
    kp, ki = 2.0 * w_n, w_n**2
    sys = discretize(*_closed_loop(robot.kd, robot.cd, stiffness_true, robot.mass_kg), dt)
    m = robot.mass_kg
    ref_rows = _lerp_table(phase_grid, np.concatenate([x_ref, dxr, ddxr], axis=1))
    int_table = np.concatenate([dxh, x_int], axis=1)
    int_rows = _lerp_table(phase_grid, int_table)
    w_lo, w_hi = 0.4 / duration_s, 2.5 / duration_s  # the rate's bounds [1/s]

    n_p = phase_grid.shape[0]
    h_p = (float(phase_grid[-1]) - float(phase_grid[0])) / (n_p - 1)
    uniform = n_p >= 2 and float(np.max(np.abs(np.diff(phase_grid) - h_p))) <= 1e-9 * h_p

    def int_at(ph: float) -> NDArray[np.float64]:
        """One row of the intended path's table at one phase (scalar arithmetic on a uniform grid)."""
        if not uniform:
            return int_rows(np.array([ph]))[0]
        pos = (ph - float(phase_grid[0])) / h_p
        i = min(max(int(pos), 0), n_p - 2)
        w = min(max(pos - i, 0.0), 1.0)
        return int_table[i] * (1.0 - w) + int_table[i + 1] * w

    law_rows = _lerp_table(*force_of_phase) if force_of_phase is not None else None
    ph_lo, ph_hi = float(phase_grid[0]), float(phase_grid[-1])
    # the patient's side of each sample, u's part that does not depend on the reference
    u_patient = (x_h @ stiffness_true.T + f_tremor) / m
    # block k covers samples [k0, k1] (its first is the last of the one before): their means by cumsum
    bounds = list(range(0, n - 1, cfg.block)) + [n - 1]
    if len(bounds) < 2:
        bounds = [0, 0]
    sensed = x_h @ stiffness_true.T + f_tremor + noise  # f_meas = -(x - x_h) K^T + tremor + noise = sensed - x K^T
    csum = np.concatenate([np.zeros((1, d)), np.cumsum(sensed, axis=0)])
    maps: dict[int, tuple] = {}

    phi_all = np.empty(n)
    x_r = np.empty((n, d))
    v_r = np.empty((n, d))
    a_r = np.empty((n, d))
    f_d = np.empty((n, d))
    u = np.empty((n, d))
    phi, omega = 0.0, 1.0 / duration_s
    s = np.concatenate([np.asarray(x0, dtype=float), np.zeros(d)])
    for b in range(len(bounds) - 1):
        k0, k1 = bounds[b], bounds[b + 1]
        lo = k0 if b == 0 else k0 + 1  # the sample k0 already has its input from the last block
        ticks = np.arange(lo, k1 + 1)
        ph = np.clip(phi + omega * dt * (ticks - k0), ph_lo, ph_hi)
        rows = ref_rows(ph)
        moving = (ph < ph_hi)[:, None]
        xr = rows[:, :d]
        vr = rows[:, d : 2 * d] * (omega * moving)
        ar = rows[:, 2 * d :] * (omega**2 * moving)
        fd = law_rows(ph) if law_rows is not None else desired_force(ph * duration_s, xr, vr)
        phi_all[lo : k1 + 1], x_r[lo : k1 + 1], v_r[lo : k1 + 1], a_r[lo : k1 + 1], f_d[lo : k1 + 1] = ph, xr, vr, ar, fd
        # u = x_r'' + c_d x_r' + k_d x_r + (K x_h + f_tremor - f_d)/m
        u[lo : k1 + 1] = ar + robot.cd * vr + robot.kd * xr + u_patient[lo : k1 + 1] - fd / m
        length = k1 - k0
        if length == 0:
            break
        if length not in maps:
            maps[length] = _block_maps(sys.phi, sys.g1, sys.g2, length, d)
        A, G, Ms, Mu = maps[length]
        ub = u[k0 : k1 + 1].ravel()
        x_mean = Ms @ s + Mu @ ub
        s = A @ s + G @ ub
        f_mean = (csum[k1 + 1] - csum[k0]) / (length + 1) - x_mean @ stiffness_true.T
        xh_meas = x_mean + f_mean @ kinv.T  # x~_h = x + K^-1 f_h, averaged over the block
        ph_mid = float(np.mean(phi_all[k0 : k1 + 1]))
        at = int_at(ph_mid)
        slope, x_at = at[:d], at[d:]
        delta = float(slope @ (xh_meas - x_at)) / (float(slope @ slope) + eps)
        tb = dt * length
        # the phase never runs backwards, nor faster than 2.5x the plan: a patient's tempo within a
        # movement is bounded, and a bad force reading (a wrong stiffness, a push) cannot send
        # the reference back to the start
        rate = min(max(omega + kp * delta, w_lo), w_hi)
        phi = phi + rate * tb
        omega = min(max(omega + ki * delta * tb, w_lo), w_hi)
        phi = min(max(phi, ph_lo), ph_hi)
    return x_r, v_r, a_r, f_d, phi_all
