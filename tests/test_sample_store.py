"""The bounded sample store: every sample up to max_samples, then evenly decimated, always the first and last."""

import pytest
import torch

from aac_torch.sample_store import SampleStore


def chunks(total, size, batch=2):
    for start in range(0, total, size):
        t = torch.arange(start, min(start + size, total), dtype=torch.float64)
        yield {"t": t, "x": t.expand(batch, -1)[..., None].clone()}


@pytest.mark.parametrize("expected", [None, "total"])
@pytest.mark.parametrize("total, size", [(1000, 10), (1001, 7), (37, 37)])
def test_without_a_bound_every_sample_is_kept(total, size, expected):
    store = SampleStore(expected=total if expected else None)
    for chunk in chunks(total, size):
        store.append(chunk)
    samples = store.samples()
    assert torch.equal(samples["t"], torch.arange(total, dtype=torch.float64))
    assert samples["x"].shape == (2, total, 1)


@pytest.mark.parametrize("expected", [None, "total"])  # a run that the bound decimates: the chunks' way
@pytest.mark.parametrize("total, size, bound", [(100001, 10, 10001), (5000, 13, 101), (50, 10, 51), (51, 10, 51)])
def test_a_bound_keeps_evenly_spaced_samples_the_first_and_the_last(total, size, bound, expected):
    store = SampleStore(bound, expected=total if expected else None)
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


@pytest.mark.parametrize("bound", [None, 1000])
def test_the_expected_samples_go_into_buffers_with_the_same_result_and_compact_checkpoints(bound):
    """With ``expected`` (what simulate passes) the samples are copied into buffers as they come: the same samples as
    the chunks joined at the end, a view of the buffers and not a copy; a checkpoint's state taken on the way holds
    the samples so far only (a view would save its whole buffer), stays as it was while the run goes on, and a
    store loaded from it goes on to the same end."""
    total, size = 301, 20
    plain, buffered = SampleStore(bound), SampleStore(bound, expected=total)
    state = None
    for k, chunk in enumerate(chunks(total, size)):
        plain.append(chunk)
        buffered.append(chunk)
        if k == 7:
            state = buffered.state_dict()
            held = {key: value.clone() for key, value in state["chunks"][0].items()}
    ends = buffered.samples()
    assert ends.keys() == plain.samples().keys()
    for key, value in plain.samples().items():
        assert torch.equal(ends[key], value), key
    assert ends["x"].untyped_storage().data_ptr() == buffered._buffers["x"].untyped_storage().data_ptr()
    saved = state["chunks"][0]
    assert saved["x"].untyped_storage().nbytes() == saved["x"].numel() * saved["x"].element_size()  # compact
    assert all(torch.equal(saved[key], held[key]) for key in held)  # the later appends left it alone
    resumed = SampleStore(bound, expected=total)
    resumed.load_state_dict(state)
    for chunk in list(chunks(total, size))[8:]:
        resumed.append(chunk)
    assert all(torch.equal(resumed.samples()[key], value) for key, value in ends.items())


def test_a_store_interrupted_in_a_copy_holds_what_it_held(monkeypatch):
    """A Ctrl-C once a chunk is copied into the buffers but before the store took it: the store is as it was, and
    the chunk appended again goes where it belongs."""
    from aac_torch import sample_store  # noqa: PLC0415

    store = SampleStore(expected=100)
    parts = list(chunks(100, 10))
    store.append(parts[0])
    real = sample_store._written

    def interrupted(*args):
        real(*args)
        raise KeyboardInterrupt

    monkeypatch.setattr(sample_store, "_written", interrupted)
    with pytest.raises(KeyboardInterrupt):
        store.append(parts[1])
    assert torch.equal(store.samples()["t"], parts[0]["t"]) and store.seen == 10
    monkeypatch.undo()
    for part in parts[1:]:
        store.append(part)
    assert torch.equal(store.samples()["t"], torch.arange(100, dtype=torch.float64))
