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
error costs no force). The loop acts at 100 Hz over a 1 kHz impedance loop, as a real robot's
high-level controller would: at each update it sends the low-level loop a setpoint — the
reference at the current phase with its velocity and acceleration, ``x_r(phi)``,
``x_r'(phi) omega``, ``x_r''(phi) omega^2``, and the prescribed force at the block's start and
predicted end (evaluated at the movement's own time ``phi T``) — which the 1 kHz loop runs as a
constant-acceleration motion with the force linear in between. That is within a micrometre (and
a tenth of a millinewton) of reading the tables at every tick's phase, and it makes a block's
input a quadratic in time, whose response is three precomputed columns. In the block where the
phase reaches its end, every tick reads the tables at its own (clipped) phase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from controller.hman import RobotParams, _closed_loop
from controller.lti import discretize, propagate
from controller.plans import is_uniform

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
    if is_uniform(grid):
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

    The closed loop is linear: the patient's share of its state is propagated once for the
    whole iteration, and only the reference's share is advanced block by block, by precomputed
    affine maps of the exact FOH recursion (its end state and the block's mean handle position):
    the numbers of a tick-by-tick simulation, without a Python loop per tick
    (``tests/test_controller_tracking.py`` holds that oracle).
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
    kd, cd = robot.kd, robot.cd
    eye = np.eye(d)

    # Tables over phase: the reference with its two phase derivatives, and the law when tabulated
    ref = np.concatenate([x_ref, dxr, ddxr], axis=1)
    ref_at = _lerp_table(phase_grid, ref)
    read_ref = _row_reader(phase_grid, ref)
    if force_of_phase is not None:
        law_grid, law_table = (np.asarray(a, dtype=float) for a in force_of_phase)
        law_at = _lerp_table(law_grid, law_table)
        read_law = _row_reader(law_grid, law_table)

    def law(ph: NDArray[np.float64], omega: float) -> NDArray[np.float64]:
        """f_d (k, d) at phases ``ph`` (inside the grid) with the rate ``omega``."""
        if force_of_phase is not None:
            return law_at(ph)
        rows = ref_at(ph)
        moving = (ph < ph_hi)[:, None]
        return np.asarray(desired_force(ph * duration_s, rows[:, :d], rows[:, d : 2 * d] * (omega * moving)), dtype=float)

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
    n_blocks = len(bounds) - 1
    k0s, k1s = np.array(bounds[:-1]), np.array(bounds[1:])
    pat_mean = ((csum[k1s + 1] - csum[k0s]) / (k1s - k0s + 1)[:, None]).tolist()
    read_int = _row_reader(phase_grid, np.concatenate([dxh, x_int], axis=1))
    steps = np.arange(cfg.block + 1) * dt
    maps: dict[tuple[int, bool], tuple] = {}

    def block_maps(length: int, first: bool):
        """(Z, G, T): [through mean x; end state] of the reference's share is ``Z z + G u_new``,
        with z = [state; the input at the block's first tick] (a later block) or the state (the
        first block, whose first input is new); for an input ``c0 + c1 tau + c2 tau^2`` it is
        ``T [z; c0; c1; c2]``."""
        if (length, first) not in maps:
            A, G, Ms, Mu = _block_maps(sys.phi, sys.g1, sys.g2, length, d)
            s_map, u_map = np.concatenate([through @ Ms, A]), np.concatenate([through @ Mu, G])
            if first:
                Z, Gn = s_map, u_map
            else:
                Z, Gn = np.concatenate([s_map, u_map[:, :d]], axis=1), u_map[:, d:]
            tau = steps[: length + 1] if first else steps[1 : length + 1]
            Gt = Gn.reshape(Gn.shape[0], tau.shape[0], d)
            T = np.concatenate([Z, *(np.einsum("rtd,t->rd", Gt, tau**p) for p in range(3))], axis=1)
            maps[(length, first)] = (Z, Gn, T)
        return maps[(length, first)]

    def pll(ph_mid: float, xh_meas: list, phi: float, omega: float, tb: float) -> tuple[float, float]:
        """One update of the type-2 PLL from a block's detector reading at its mean phase."""
        at = read_int(ph_mid)
        num = den = 0.0
        for j in range(d):
            slope = at[j]
            num += slope * (xh_meas[j] - at[d + j])
            den += slope * slope
        delta = num / (den + eps)
        # the phase never runs backwards, nor faster than 2.5x the plan: a patient's tempo within a
        # movement is bounded, and a bad force reading (a wrong stiffness, a push) cannot send
        # the reference back to the start
        rate = min(max(omega + kp * delta, w_lo), w_hi)
        return min(max(phi + rate * tb, ph_lo), ph_hi), min(max(omega + ki * delta * tb, w_lo), w_hi)

    x_r, v_r, a_r, f_d = (np.empty((n, d)) for _ in range(4))
    phi_all = np.empty(n)
    setpoints: list[tuple] = []  # (lo, k1, k0, phi, omega, tau_l, row, f at the end) per setpoint block
    phi, omega = 0.0, 1.0 / duration_s
    z = [0.0] * (2 * d)  # the reference's share of the state (and, after the first block, its last input)
    prev_end = 0.0  # the phase of the last block's last tick
    for b in range(n_blocks):
        k0, k1 = bounds[b], bounds[b + 1]
        first = b == 0
        lo = k0 if first else k0 + 1  # the sample k0 already has its input from the last block
        length = k1 - k0
        tau_l = dt * length
        if phi >= ph_hi and not first:
            # the phase has reached its end and stays there (it never runs backwards): every later
            # tick holds the reference's last row
            ph_rest = np.full(n - lo, ph_hi)
            x_r[lo:], v_r[lo:], a_r[lo:] = ref_at(ph_rest)[:, :d], 0.0, 0.0
            f_d[lo:], phi_all[lo:] = law(ph_rest, omega), ph_hi
            break
        ph_end = phi + omega * tau_l
        if ph_end < ph_hi:
            # A setpoint block. At each update the high-level loop sends the low-level one the
            # reference at the block's start phase with its velocity and acceleration (x, x' omega,
            # x'' omega^2) and the law at the block's start and (predicted) end; the 1 kHz loop runs
            # x_r(tau) = x + v tau + a tau^2 / 2 and the law linearly between the two, tau from the
            # block's start. The input is then a quadratic in tau, c0 + c1 tau + c2 tau^2, and the
            # block's response is three precomputed columns.
            row = read_ref(phi)
            if force_of_phase is not None:
                f0, f1 = read_law(phi), read_law(ph_end)
            else:
                f_ends = law(np.array([phi, ph_end]), omega).tolist()
                f0, f1 = f_ends[0], f_ends[1]
            om2 = omega * omega
            c0, c1, c2 = [], [], []
            for j in range(d):
                xj, vj, aj = row[j], row[d + j] * omega, row[2 * d + j] * om2
                c0.append(aj + cd * vj + kd * xj - f0[j] / m)
                c1.append(cd * aj + kd * vj - ((f1[j] - f0[j]) / (m * tau_l) if length else 0.0))
                c2.append(0.5 * kd * aj)
            setpoints.append((lo, k1, k0, phi, omega, tau_l, row[: 3 * d] + f0, f1))
            if length == 0:
                break
            both = (block_maps(length, first)[2] @ np.array(z + c0 + c1 + c2)).tolist()
            z = both[d:] + [c0[j] + tau_l * (c1[j] + tau_l * c2[j]) for j in range(d)]
            if first:  # the mean phase of ticks k0..k1
                ph_mid = phi + 0.5 * omega * tau_l
            else:
                ph_mid = (length * phi + omega * dt * (length * (length + 1) // 2) + prev_end) / (length + 1)
            prev_end = ph_end
        else:
            # the phase reaches its end in this block: tick by tick, each tick's phase clipped
            ph = np.minimum(phi + omega * steps[lo - k0 : length + 1], ph_hi)
            rows = ref_at(ph)
            moving = (ph < ph_hi)[:, None]
            xr, vr, ar = rows[:, :d], rows[:, d : 2 * d] * (omega * moving), rows[:, 2 * d :] * (omega * omega * moving)
            fd = law(ph, omega)
            x_r[lo : k1 + 1], v_r[lo : k1 + 1], a_r[lo : k1 + 1], f_d[lo : k1 + 1] = xr, vr, ar, fd
            phi_all[lo : k1 + 1] = ph
            uref = ar + cd * vr + kd * xr - fd / m
            if length == 0:
                break
            Z, Gn, _ = block_maps(length, first)
            both = (Z @ np.array(z) + Gn @ uref.ravel()).tolist()
            z = both[d:] + uref[-1].tolist()
            ph_mid = (float(ph.sum()) + (0.0 if first else prev_end)) / (length + 1)
            prev_end = float(ph[-1])
        # the PLL: the detector's reading against the intended path at the block's mean phase
        xh_meas = [both[j] + pat_mean[b][j] for j in range(d)]
        phi, omega = pll(ph_mid, xh_meas, phi, omega, tau_l)

    if setpoints:  # the setpoint blocks' ticks, all at once
        lo_, k1_, k0_, ph0, om, tl, rows_b, f_end = (np.array(c) for c in zip(*setpoints, strict=True))
        counts = k1_ - lo_ + 1
        ticks = np.arange(int(counts.sum())) + np.repeat(lo_ - (np.cumsum(counts) - counts), counts)
        tau = (ticks - np.repeat(k0_, counts)) * dt
        om_t, tl_t = np.repeat(om, counts)[:, None], np.repeat(np.where(tl > 0, tl, 1.0), counts)[:, None]
        rows_t, f_end_t = np.repeat(rows_b, counts, axis=0), np.repeat(f_end, counts, axis=0)
        x, v, a, f0 = rows_t[:, :d], rows_t[:, d : 2 * d] * om_t, rows_t[:, 2 * d : 3 * d] * om_t**2, rows_t[:, 3 * d :]
        tc = tau[:, None]
        x_r[ticks] = x + tc * (v + 0.5 * tc * a)
        v_r[ticks] = v + tc * a
        a_r[ticks] = a
        f_d[ticks] = f0 + (f_end_t - f0) * (tc / tl_t)
        phi_all[ticks] = np.repeat(ph0, counts) + om_t[:, 0] * tau
    return x_r, v_r, a_r, f_d, phi_all


def _row_reader(grid: NDArray[np.float64], table: NDArray[np.float64]):
    """``read(ph) -> list``: the rows of ``table`` interpolated linearly at one phase (clipped to
    the grid), as floats — by index arithmetic on a uniform grid, else ``np.interp``."""
    if is_uniform(grid):
        g0, last = float(grid[0]), grid.shape[0] - 2
        inv_h = (grid.shape[0] - 1) / (float(grid[-1]) - g0)
        k = table.shape[1]
        flat = table.ravel().tolist()  # one list of floats (floats, unlike rows, are no garbage-collector work)

        def read(ph: float) -> list:
            pos = (ph - g0) * inv_h
            i = min(max(int(pos), 0), last)
            w = min(max(pos - i, 0.0), 1.0)
            a = i * k
            return [flat[a + j] + w * (flat[a + k + j] - flat[a + j]) for j in range(k)]

        return read
    lookup = _lerp_table(grid, table)
    return lambda ph: lookup(np.array([ph]))[0].tolist()
