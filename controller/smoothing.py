"""Savitzky–Golay smoothing and differentiation along the first axis (scipy's ``mode="interp"``).

``scipy.signal.savgol_filter`` fits the edge polynomials anew on every call (``polyfit`` per
column and edge), which costs milliseconds on a demonstration or a reference table. The fit is
linear in the samples, so each edge is a fixed ``(h, window)`` matrix; here the interior kernel
and both edge matrices are computed once per ``(window, order, deriv, delta)`` and applied with
``scipy.ndimage.correlate1d`` and two small products. The result equals
``savgol_filter(x, window, order, deriv, delta, axis=0, mode="interp")`` to rounding (tested).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.ndimage
from numpy.typing import NDArray

__all__ = ["savgol"]


@functools.lru_cache(maxsize=64)
def _matrices(window: int, order: int, deriv: int, delta: float):
    """(interior correlation kernel (window,), left edge (h, window), right edge (h, window))."""
    h = window // 2
    offsets = np.arange(-h, h + 1, dtype=float)
    # polynomial coefficients (in sample offsets) of the least-squares fit to one window
    proj = np.linalg.pinv(np.vander(offsets, order + 1, increasing=True))  # (order+1, window)

    def evaluate(s: NDArray[np.float64]) -> NDArray[np.float64]:
        # the deriv-th derivative of sum_k c_k s^k, in units of delta
        m = np.zeros((s.shape[0], order + 1))
        for k in range(deriv, order + 1):
            m[:, k] = math.factorial(k) / math.factorial(k - deriv) * s ** (k - deriv)
        return m / delta**deriv

    kernel = (evaluate(np.zeros(1)) @ proj)[0]
    return kernel, evaluate(offsets[:h]) @ proj, evaluate(offsets[h + 1 :]) @ proj


def savgol(x: NDArray[np.float64], window: int, order: int, deriv: int = 0, delta: float = 1.0) -> NDArray[np.float64]:
    """Savitzky–Golay filter of ``x`` (n, ...) along axis 0, edges by polynomial fit (``interp``).

    ``window`` is odd, ``order < window <= n``; ``delta`` is the sample spacing.
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    if window % 2 != 1 or not order < window <= n:
        raise ValueError(f"savgol needs an odd window in ({order}, {n}], got {window}")
    kernel, left, right = _matrices(int(window), int(order), int(deriv), float(delta))
    out = scipy.ndimage.correlate1d(x, kernel, axis=0, mode="constant")
    h = window // 2
    flat = x.reshape(n, -1)
    out.reshape(n, -1)[:h] = left @ flat[:window]
    out.reshape(n, -1)[n - h :] = right @ flat[n - window :]
    return out
