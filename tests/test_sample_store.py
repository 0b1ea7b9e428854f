"""The bounded sample store: every sample up to max_samples, then evenly decimated, always the first and last."""

import pytest
import torch

from aac_torch.sample_store import SampleStore


def chunks(total, size, batch=2):
    for start in range(0, total, size):
        t = torch.arange(start, min(start + size, total), dtype=torch.float64)
        yield {"t": t, "x": t.expand(batch, -1)[..., None].clone()}


@pytest.mark.parametrize("total, size", [(1000, 10), (1001, 7), (37, 37)])
def test_without_a_bound_every_sample_is_kept(total, size):
    store = SampleStore()
    for chunk in chunks(total, size):
        store.append(chunk)
    samples = store.samples()
    assert torch.equal(samples["t"], torch.arange(total, dtype=torch.float64))
    assert samples["x"].shape == (2, total, 1)


@pytest.mark.parametrize("total, size, bound", [(100001, 10, 10001), (5000, 13, 101), (50, 10, 51)])
def test_a_bound_keeps_evenly_spaced_samples_the_first_and_the_last(total, size, bound):
    store = SampleStore(bound)
    for chunk in chunks(total, size):
        store.append(chunk)
        assert sum(c["t"].numel() for c in store._chunks) < bound  # never more held, however long the run
    t = store.samples()["t"]
    assert t.numel() <= bound and t[0] == 0 and t[-1] == total - 1
    steps = t[1:-1].diff()
    stride = store.stride
    assert (steps == stride).all() and (t[:-1] % stride == 0).all()
    assert t.numel() > bound // 2  # decimated no further than needed
    assert torch.equal(store.samples()["x"][0, :, 0], t)


def test_empty_store_has_no_samples():
    assert SampleStore(10).samples() == {}
