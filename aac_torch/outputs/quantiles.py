"""Quantiles over a batch's runs, NaN left out: the bands of the figures of many runs."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def nanquantile(values: np.ndarray, quantiles: float | Sequence[float]) -> np.ndarray:
    """``np.nanquantile(values, quantiles, axis=0)`` (its default, linear method), the same numbers, for values
    (B, ...) of float64: (Q, ...) for a sequence of Q quantiles, (...) for one. A slice of NaN only gives NaN, without
    numpy's warning.

    numpy takes each slice on its own (apply_along_axis over the slices, whether they hold NaN or not): 10 s of the
    figures of a 256-run IBVS batch, where one sort of the whole array takes milliseconds. The interpolation is
    numpy's ``_lerp``, so the results agree bit for bit (``tests/test_quantiles.py``)."""
    values = np.asarray(values)
    ordered = np.sort(values, axis=0)  # NaN sorts last
    count = np.asarray(values.shape[0] - np.isnan(values).sum(axis=0))  # (...): the numbers of each slice
    q = np.asarray(quantiles, dtype=np.float64)
    virtual = (count - 1) * q.reshape(q.shape + (1,) * count.ndim)  # (Q, ...): numpy's (n - 1) q
    previous = np.floor(virtual)
    last = np.maximum(count - 1, 0)
    # at or beyond the last number (q = 1) numpy takes the last one for both ends, as these minimums do
    lower = np.minimum(previous, last).astype(np.intp)
    upper = np.minimum(previous + 1, last).astype(np.intp)
    flat = (lower.reshape(-1, *count.shape), upper.reshape(-1, *count.shape))
    a, b = (np.take_along_axis(ordered, index, axis=0).reshape(virtual.shape) for index in flat)
    gamma = virtual - previous
    difference = b - a
    result = np.array(a + difference * gamma)  # an array, also of one quantile of 1-d values, for out=
    np.subtract(b, difference * (1 - gamma), out=result, where=gamma >= 0.5)  # numpy's _lerp, for its bits
    return np.where(count == 0, np.nan, result)[()]  # one number, as numpy gives, for 1-d values and one q
