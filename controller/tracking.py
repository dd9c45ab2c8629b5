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
from controller.lti import discretize, propagate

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
    if _uniform(grid):
        g0, last, inv_h = float(grid[0]), n_p - 2, 1.0 / h
        lower, step = table[:-1], table[1:] - table[:-1]

        def lookup(ph: NDArray[np.float64]) -> NDArray[np.float64]:
            pos = np.minimum(np.maximum((ph - g0) * inv_h, 0.0), last + 1.0)  # (ufuncs: np.clip costs more)
            i = np.minimum(pos.astype(np.intp), last)
            return np.take(lower, i, axis=0) + (pos - i)[:, None] * np.take(step, i, axis=0)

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
    ph_lo, ph_hi = float(phase_grid[0]), float(phase_grid[-1])
    w_lo, w_hi = 0.4 / duration_s, 2.5 / duration_s  # the rate's bounds [1/s]

    # What a tick needs, as one table over phase: the reference, its two phase derivatives and (when
    # tabulated) the law. A law table on a refinement of the phase grid carries the reference
    # resampled onto it — linear interpolation of a piecewise-linear function on a grid holding all
    # its knots is the same function — so a single lookup serves both.
    ref = np.concatenate([x_ref, dxr, ddxr], axis=1)
    law_lookup = None
    if force_of_phase is not None and _refines(np.asarray(force_of_phase[0], dtype=float), phase_grid):
        grid = np.asarray(force_of_phase[0], dtype=float)
        table = np.concatenate([_lerp_table(phase_grid, ref)(grid), np.asarray(force_of_phase[1], dtype=float)], axis=1)
    else:
        grid, table = phase_grid, ref
        if force_of_phase is not None:
            law_lookup = _lerp_table(*force_of_phase)
    tabulated_law = table.shape[1] == 4 * d
    rows_at = _lerp_table(grid, table)
    # u = x_r'' + c_d x_r' + k_d x_r + (K x_h + f_tremor - f_d)/m: the reference's part is
    # rows @ W(omega), with x_r' = x_ref' omega and x_r'' = x_ref'' omega^2 (and -f_d/m from the table)
    eye = np.eye(d)

    k_w = np.zeros((table.shape[1], d))  # rows @ W: the position and law columns, fixed ...
    k_w[:d] = robot.kd * eye
    if tabulated_law:
        k_w[3 * d :] = -eye / m
    v_w, a_w = np.zeros_like(k_w), np.zeros_like(k_w)  # ... and the derivatives', scaled by omega
    v_w[d : 2 * d] = robot.cd * eye
    a_w[2 * d : 3 * d] = eye

    # W(omega) = k_w + omega v_w + omega^2 a_w: the three never share a row, so it is the sum's rows
    # scaled by omega^0, omega^1, omega^2
    k_all = k_w + v_w + a_w
    expo = np.zeros(table.shape[1])
    expo[d : 2 * d], expo[2 * d : 3 * d] = 1.0, 2.0

    def weights(omega: float, moving: bool) -> NDArray[np.float64]:
        return np.power(omega, expo)[:, None] * k_all if moving else k_w

    # a block's rows before the phase reaches its end, on a uniform grid: the lower row and the
    # step to the next in one gather (the general lookup clips and serves the last blocks)
    n_t = grid.shape[0]
    fast = _uniform(grid)
    t0_, inv_ht = float(grid[0]), (n_t - 1) / (float(grid[-1]) - float(grid[0]))
    c_t = table.shape[1]
    lower_step = np.concatenate([table[:-1], table[1:] - table[:-1]], axis=1)

    def block_rows(ph: NDArray[np.float64]) -> NDArray[np.float64]:
        pos = ph - t0_
        pos *= inv_ht
        i = pos.astype(np.intp)
        pos -= i
        ls = lower_step.take(i, axis=0)
        return ls[:, :c_t] + pos[:, None] * ls[:, c_t:]

    # Superposition: the closed loop is linear, so its state is the response to the start state
    # and the patient (which the phase does not change: propagated for the whole iteration at
    # once) plus the response to the reference (zero start state), the only part advanced block
    # by block.
    u_patient = (x_h @ stiffness_true.T + f_tremor) / m
    s_pat = propagate(sys, np.concatenate([np.asarray(x0, dtype=float), np.zeros(d)]), u_patient)
    # the phase detector's input, x~_h = x + K^-1 f_h with f_h = (K x_h + tremor + noise) - K x:
    # averaged over a block, (I - K^-1 K) mean(x) + mean(K^-1 (K x_h + tremor + noise)); the
    # patient's share of it for every block at once, by cumsum
    through = eye - kinv @ stiffness_true
    sensed = s_pat[:, :d] @ through.T + (x_h @ stiffness_true.T + f_tremor + noise) @ kinv.T
    csum = np.concatenate([np.zeros((1, d)), np.cumsum(sensed, axis=0)])
    bounds = list(range(0, n - 1, cfg.block)) + [n - 1]
    if len(bounds) < 2:
        bounds = [0, 0]
    k0s, k1s = np.array(bounds[:-1]), np.array(bounds[1:])
    pat_mean = ((csum[k1s + 1] - csum[k0s]) / (k1s - k0s + 1)[:, None]).tolist()
    n_p = phase_grid.shape[0]
    h_p = (ph_hi - ph_lo) / (n_p - 1)
    uniform = _uniform(phase_grid)
    int_table = np.concatenate([dxh, x_int], axis=1)
    int_rows = _lerp_table(phase_grid, int_table)
    int_list = int_table.tolist()
    steps = np.arange(cfg.block + 1) * dt
    maps: dict[tuple[int, bool], tuple] = {}

    def block_maps(length: int, first: bool):
        """(Z, G): [through mean x; end state] of the reference's share = Z z + G u_new, with
        z = [state; the input at the block's first tick] (a later block) or the state (the first
        block, whose first input is new)."""
        if (length, first) not in maps:
            A, G, Ms, Mu = _block_maps(sys.phi, sys.g1, sys.g2, length, d)
            s_map, u_map = np.concatenate([through @ Ms, A]), np.concatenate([through @ Mu, G])
            if first:
                maps[(length, first)] = (s_map, u_map)
            else:
                maps[(length, first)] = (np.concatenate([s_map, u_map[:, :d]], axis=1), u_map[:, d:])
        return maps[(length, first)]

    phi_all = np.empty(n)
    omega_all = np.empty(n)
    f_law = np.empty((n, d))  # the law per tick, when it is not in the table
    phi, omega = 0.0, 1.0 / duration_s
    z = np.zeros(2 * d)  # the reference's share of the state (and, after the first block, its last input)
    for b in range(len(bounds) - 1):
        k0, k1 = bounds[b], bounds[b + 1]
        first = b == 0
        lo = k0 if first else k0 + 1  # the sample k0 already has its input from the last block
        length = k1 - k0
        if phi >= ph_hi and not first:
            # the phase has reached its end and stays there (it never runs backwards): every later
            # tick holds the reference's last row, whatever the rate does
            phi_all[lo:], omega_all[lo:] = ph_hi, omega
            if not tabulated_law:
                ph_end = np.full(n - lo, ph_hi)
                rows = rows_at(ph_end)
                f_law[lo:] = law_lookup(ph_end) if law_lookup is not None else desired_force(
                    ph_end * duration_s, rows[:, :d], np.zeros((n - lo, d)))
            break
        ph = np.multiply(steps[lo - k0 : length + 1], omega, dtype=np.float64)
        ph += phi
        end_reached = float(ph[-1]) >= ph_hi
        if end_reached:
            np.minimum(ph, ph_hi, out=ph)
        rows = block_rows(ph) if fast and not end_reached else rows_at(ph)
        if tabulated_law:
            if not end_reached:
                uref = rows @ weights(omega, True)
            else:
                moving = ph < ph_hi
                uref = np.where(moving[:, None], rows @ weights(omega, True), rows @ weights(omega, False))
        else:
            moving = ph < ph_hi
            xr = rows[:, :d]
            vr = rows[:, d : 2 * d] * (omega * moving[:, None])
            fd = law_lookup(ph) if law_lookup is not None else desired_force(ph * duration_s, xr, vr)
            f_law[lo : k1 + 1] = fd
            uref = (rows @ weights(omega, True) if not end_reached else
                    np.where(moving[:, None], rows @ weights(omega, True), rows @ weights(omega, False))) - fd / m
        phi_all[lo : k1 + 1] = ph
        omega_all[lo : k1 + 1] = omega
        if length == 0:
            break
        Z, G = block_maps(length, first)
        both = Z @ z + G @ uref.ravel()  # [through mean x; the end state], the reference's share
        z = np.concatenate([both[d:], uref[-1]])
        # the PLL, in floats: the detector's reading against the intended path at the block's mean phase
        xh_meas = [v + w for v, w in zip(both[:d].tolist(), pat_mean[b], strict=True)]
        if not end_reached:  # the mean of lo..k1's phases, linear in the tick, and of tick k0's
            ph_sum = length * phi + omega * dt * (length * (length + 1) // 2) if not first else float(ph.sum())
        else:
            ph_sum = float(ph.sum())
        ph_mid = (ph_sum + (0.0 if first else phi_all[k0])) / (length + 1)
        if uniform:
            pos = (ph_mid - ph_lo) / h_p
            i = min(max(int(pos), 0), n_p - 2)
            w = min(max(pos - i, 0.0), 1.0)
            lower, upper = int_list[i], int_list[i + 1]
            at = [a + w * (c - a) for a, c in zip(lower, upper, strict=True)]
        else:
            at = int_rows(np.array([ph_mid]))[0].tolist()
        num = sum(at[j] * (xh_meas[j] - at[d + j]) for j in range(d))
        den = sum(at[j] * at[j] for j in range(d))
        delta = num / (den + eps)
        tb = dt * length
        # the phase never runs backwards, nor faster than 2.5x the plan: a patient's tempo within a
        # movement is bounded, and a bad force reading (a wrong stiffness, a push) cannot send
        # the reference back to the start
        rate = min(max(omega + kp * delta, w_lo), w_hi)
        phi = min(max(phi + rate * tb, ph_lo), ph_hi)
        omega = min(max(omega + ki * delta * tb, w_lo), w_hi)
    # the reference the ticks were given, read once for all of them
    rows = rows_at(phi_all)
    moving = (phi_all < ph_hi)[:, None]
    x_r = rows[:, :d]
    v_r = rows[:, d : 2 * d] * (omega_all[:, None] * moving)
    a_r = rows[:, 2 * d : 3 * d] * (omega_all[:, None] ** 2 * moving)
    f_d = rows[:, 3 * d :] if tabulated_law else f_law
    return x_r, v_r, a_r, f_d, phi_all


def _refines(fine: NDArray[np.float64], coarse: NDArray[np.float64]) -> bool:
    """Both grids uniform over the same range, and every coarse knot a knot of ``fine``."""
    nf, nc = fine.shape[0], coarse.shape[0]
    if nf < 2 or nc < 2 or (nf - 1) % (nc - 1) != 0:
        return False
    if abs(float(fine[0]) - float(coarse[0])) > 1e-12 or abs(float(fine[-1]) - float(coarse[-1])) > 1e-12:
        return False
    return _uniform(fine) and _uniform(coarse)


def _uniform(grid: NDArray[np.float64]) -> bool:
    """At least two points, equally spaced (to 1e-9 of the spacing)."""
    n = grid.shape[0]
    if n < 2:
        return False
    h = (float(grid[-1]) - float(grid[0])) / (n - 1)
    return float(np.max(np.abs(np.diff(grid) - h))) <= 1e-9 * abs(h)
