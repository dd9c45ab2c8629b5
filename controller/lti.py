"""Exact sampling of linear time-invariant systems driven through a first-order hold.

For ``s' = A s + B u`` with ``u`` linear between samples ``t_k = k h``:

    s_{k+1} = Phi s_k + G1 u_k + G2 (u_{k+1} - u_k),
    Phi = e^{A h},  G1 = int_0^h e^{A r} dr B,  G2 = int_0^h e^{A r} (h - r)/h dr B,

all read off one matrix exponential of ``[[A h, B h, 0], [0, 0, I], [0, 0, 0]]``.
A whole trajectory is propagated in the modal basis of ``Phi`` as first-order IIR filters
(``scipy.signal.lfilter``), which is what makes a 10 s, 1 kHz iteration cost well under a millisecond.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.signal
from numpy.typing import NDArray

from controller.errors import NumericalError

__all__ = ["Discrete", "foh_discretize", "propagate", "propagate_zero_state"]


class Discrete(NamedTuple):
    phi: NDArray[np.float64]
    g1: NDArray[np.float64]
    g2: NDArray[np.float64]
    modal: tuple[NDArray[np.complex128], NDArray[np.complex128], NDArray[np.complex128]] | None


def foh_discretize(a: NDArray[np.float64], b: NDArray[np.float64], h: float) -> Discrete:
    ns, nu = a.shape[0], b.shape[1]
    m = np.zeros((ns + 2 * nu, ns + 2 * nu))
    m[:ns, :ns] = a * h
    m[:ns, ns : ns + nu] = b * h
    m[ns : ns + nu, ns + nu :] = np.eye(nu)
    e = scipy.linalg.expm(m)
    phi, g1, g2 = e[:ns, :ns], e[:ns, ns : ns + nu], e[:ns, ns + nu :]
    for arr in (phi, g1, g2):
        if not np.all(np.isfinite(arr)):
            raise NumericalError("system", "discretisation is not finite")
    lam, vec = np.linalg.eig(phi)
    modal = (lam, vec, np.linalg.inv(vec)) if np.linalg.cond(vec) < 1e8 else None
    return Discrete(phi, g1, g2, modal)


@functools.lru_cache(maxsize=128)
def cached_foh(a_key: tuple, b_key: tuple, shape_a: tuple, shape_b: tuple, h: float) -> Discrete:
    return foh_discretize(np.array(a_key).reshape(shape_a), np.array(b_key).reshape(shape_b), h)


def discretize(a: NDArray[np.float64], b: NDArray[np.float64], h: float) -> Discrete:
    """:func:`foh_discretize`, cached on the matrices' values."""
    return cached_foh(tuple(a.ravel()), tuple(b.ravel()), a.shape, b.shape, float(h))


def propagate(d: Discrete, s0: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
    """States ``s_0 .. s_{N-1}``, shape (N, n_states), for inputs ``u`` of shape (N, n_inputs)."""
    n_steps = u.shape[0]
    out = np.empty((n_steps, s0.shape[0]))
    out[0] = s0
    if n_steps == 1:
        return out
    drive = u[:-1] @ d.g1.T + (u[1:] - u[:-1]) @ d.g2.T  # G1 u_k + G2 (u_{k+1} - u_k)
    if d.modal is not None:
        lam, vec, inv = d.modal
        q0 = inv @ s0
        g = drive @ inv.T
        q = np.empty((n_steps - 1, lam.shape[0]), dtype=complex)
        for i, li in enumerate(lam):
            # q_{k+1} = lambda_i q_k + g_k: a first-order IIR filter started from q_0
            q[:, i] = scipy.signal.lfilter([1.0], [1.0, -li], g[:, i], zi=[li * q0[i]])[0]
        out[1:] = np.real(q @ vec.T)
    else:  # a defective (repeated-pole) system: the plain recursion
        s = s0.astype(float).copy()
        for k in range(n_steps - 1):
            s = d.phi @ s + drive[k]
            out[k + 1] = s
    return out


def propagate_zero_state(d: Discrete, u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Zero-state responses of a single-input system to many input columns.

    ``u`` shape (N, k) — k independent scalar input signals; returns (N, n_states, k).
    """
    if d.g1.shape[1] != 1:
        raise NumericalError("system", "propagate_zero_state needs a single-input system")
    n_steps, k = u.shape
    ns = d.phi.shape[0]
    out = np.zeros((n_steps, ns, k))
    if n_steps == 1:
        return out
    du = u[1:] - u[:-1]
    if d.modal is None:
        s = np.zeros((ns, k))
        for i in range(n_steps - 1):
            s = d.phi @ s + d.g1 @ u[i][None, :] + d.g2 @ du[i][None, :]
            out[i + 1] = s
        return out
    lam, vec, inv = d.modal
    w1 = inv @ d.g1[:, 0]
    w2 = inv @ d.g2[:, 0]
    q = np.empty((n_steps - 1, ns, k), dtype=complex)
    for i, li in enumerate(lam):
        g = w1[i] * u[:-1] + w2[i] * du
        q[:, i, :] = scipy.signal.lfilter([1.0], [1.0, -li], g, axis=0)
    out[1:] = np.real(np.einsum("sm,nmk->nsk", vec, q))
    return out
