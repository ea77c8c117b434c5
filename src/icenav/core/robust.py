"""Robust statistics for per-frame hot paths: ``np.median``'s exact value at a fraction of its cost.

``np.median`` of an even count partitions around both middle elements, which numpy does about four
times slower than around one; the lower middle is the largest element left of the upper one."""

from __future__ import annotations

import numpy as np

#: the robust sigma of a Gaussian from its median absolute deviation
MAD_TO_SIGMA = 1.4826


def median(x: np.ndarray) -> float:
    """``float(np.median(x))`` of a finite array, bit for bit (any shape; NaN for an empty one)."""
    v = np.asarray(x).ravel()
    n = v.size
    if n == 0:
        return float("nan")
    k = n // 2
    p = np.partition(v, k)
    if n % 2:
        return float(p[k])
    two = np.array([p[:k].max(), p[k]], dtype=p.dtype)
    return float(two.mean())  # as np.median averages them (in the array's own precision)


def mad_sigma(x: np.ndarray, centre: float | None = None) -> float:
    """``MAD_TO_SIGMA`` times the median absolute deviation of ``x`` from ``centre`` (its median)."""
    v = np.asarray(x)
    c = median(v) if centre is None else centre
    return MAD_TO_SIGMA * median(np.abs(v - c))  # a Python float keeps a float array's precision
