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
):
    """Run the phase-tracked iteration block by block; return the reference it produced.

    Parameters
    ----------
    phase_grid : (n_p,) phases in [0, 1]; x_ref, x_int : (n_p, d) the planned reference and the
        estimated intended path on that grid [m]; stiffness_est : (d, d) the learner's K^ [N/m];
        duration_s : the nominal movement time T [s]; desired_force(t_mov, x_r, v_r) -> (n, d) [N].
    t, x_h, f_tremor, noise : the patient's movement on the control grid (hidden from the tracker
        except through the simulated sensor); stiffness_true : the simulated arm; x0 : (d,) [m].

    Returns
    -------
    x_r, v_r, a_r, f_d : (n_steps, d) arrays, and the phase estimate ``phi`` (n_steps,).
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

    def interp(ph, arr):
        return np.stack([np.interp(ph, phase_grid, arr[:, j]) for j in range(d)], axis=1)

    phi_all = np.empty(n)
    x_r = np.empty((n, d))
    v_r = np.empty((n, d))
    a_r = np.empty((n, d))
    f_d = np.empty((n, d))
    u = np.empty((n, d))
    phi, omega = 0.0, 1.0 / duration_s
    s = np.concatenate([np.asarray(x0, dtype=float), np.zeros(d)])
    k0 = 0
    first = True
    while k0 < n - 1 or first:
        lo = k0 if first else k0 + 1  # the sample k0 already has its input from the last block
        k1 = min(n - 1, k0 + cfg.block)
        ticks = np.arange(lo, k1 + 1)
        ph = np.clip(phi + omega * dt * (ticks - k0), phase_grid[0], phase_grid[-1])
        moving = (ph < phase_grid[-1])[:, None]
        xr = interp(ph, x_ref)
        vr = interp(ph, dxr) * omega * moving
        ar = interp(ph, ddxr) * omega**2 * moving
        fd = desired_force(ph * duration_s, xr, vr)
        phi_all[ticks], x_r[ticks], v_r[ticks], a_r[ticks], f_d[ticks] = ph, xr, vr, ar, fd
        # u = x_r'' + c_d x_r' + k_d x_r + (K x_h + f_tremor - f_d)/m
        u[ticks] = ar + robot.cd * vr + robot.kd * xr + (x_h[ticks] @ stiffness_true.T + f_tremor[ticks] - fd) / m
        first = False
        if k1 == k0:
            break
        # a block of ten ticks: the plain recursion beats setting up IIR filters
        ub = u[k0 : k1 + 1]
        drive = ub[:-1] @ sys.g1.T + (ub[1:] - ub[:-1]) @ sys.g2.T
        states = np.empty((ub.shape[0], s.shape[0]))
        states[0] = s
        for i in range(drive.shape[0]):
            s = sys.phi @ s + drive[i]
            states[i + 1] = s
        x = states[:, :d]
        f_meas = -(x - x_h[k0 : k1 + 1]) @ stiffness_true.T + f_tremor[k0 : k1 + 1] + noise[k0 : k1 + 1]
        xh_meas = np.mean(x + f_meas @ kinv.T, axis=0)  # x~_h = x + K^-1 f_h
        ph_mid = float(np.mean(phi_all[k0 : k1 + 1]))
        slope = interp(np.array([ph_mid]), dxh)[0]
        delta = float(slope @ (xh_meas - interp(np.array([ph_mid]), x_int)[0])) / (float(slope @ slope) + eps)
        tb = dt * (k1 - k0)
        # the phase never runs backwards, nor faster than 2.5x the plan: a patient's tempo within a
        # movement is bounded, and a bad force reading (a wrong stiffness, a push) cannot send
        # the reference back to the start
        rate = float(np.clip(omega + kp * delta, 0.4 / duration_s, 2.5 / duration_s))
        phi = phi + rate * tb
        omega = float(np.clip(omega + ki * delta * tb, 0.4 / duration_s, 2.5 / duration_s))
        phi = float(np.clip(phi, phase_grid[0], phase_grid[-1]))
        k0 = k1
    return x_r, v_r, a_r, f_d, phi_all
