"""outputs.quantiles.nanquantile against numpy's np.nanquantile(..., axis=0): the same numbers, bit for bit."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from aac_torch.outputs.quantiles import nanquantile

QUANTILES = st.one_of(st.floats(0.0, 1.0), st.lists(st.floats(0.0, 1.0), min_size=1, max_size=4))
ELEMENTS = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),  # NaN, inf and extremes among them
                     st.sampled_from([np.nan, 0.0, -0.0, 1.0]))


def numpys(values: np.ndarray, quantiles) -> np.ndarray:
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN slice, inf - inf
        return np.nanquantile(values, quantiles, axis=0)


@settings(max_examples=300, deadline=None)
@given(values=hnp.arrays(np.float64, hnp.array_shapes(min_dims=1, max_dims=3, min_side=1, max_side=9),
                         elements=ELEMENTS),
       quantiles=QUANTILES)
def test_the_same_bits_as_numpy_for_any_values_and_quantiles(values, quantiles):
    expected = numpys(values, quantiles)
    with np.errstate(invalid="ignore"):
        got = nanquantile(values, quantiles)
    assert got.shape == expected.shape and got.dtype == expected.dtype
    assert np.array_equal(got, expected, equal_nan=True)


@pytest.mark.parametrize("runs", [1, 2, 255, 1024])
def test_a_batch_s_band_with_frozen_runs_is_numpy_s(runs):
    """What the figures draw: 10-50-90 % over the runs, runs frozen (NaN) from some time on, all of them at the end."""
    rng = np.random.default_rng(runs)
    values = rng.normal(size=(runs, 400))
    for run in range(runs):
        values[run, rng.integers(100, 400):] = np.nan
    values[:, -5:] = np.nan
    got = nanquantile(values, [0.1, 0.5, 0.9])
    assert np.array_equal(got, numpys(values, [0.1, 0.5, 0.9]), equal_nan=True)
    assert np.isnan(got[:, -5:]).all() and not np.isnan(got[:, :100]).any()
