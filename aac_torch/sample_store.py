"""The samples a run keeps for trajectory.npz, figures and metrics, in memory bounded however long the run.

Samples arrive segment by segment at the ``dt_sample`` grid (TensorBoard sees every one as it arrives). The store
keeps them all up to ``max_samples``; past that it keeps every other one and doubles its stride, again as often as
needed, so a 1000 s run holds at most ``max_samples`` samples, evenly spaced from t = 0, and always its last one.
"""

from __future__ import annotations

import torch

from aac_torch.errors import check_count

Samples = dict[str, torch.Tensor]  # "t": (S,); every other entry (B, S, ...)


def _take(chunk: Samples, keep: torch.Tensor) -> Samples:
    """The samples at ``keep`` along the time axis: the first of "t" (and "index"), the second of the rest."""
    return {key: value[keep] if value.ndim == 1 else value[:, keep] for key, value in chunk.items()}


def _cat(chunks: list[Samples]) -> Samples:
    if len(chunks) == 1:  # one chunk (the buffers' views): as it is, without a copy
        return dict(chunks[0])
    return {key: torch.cat([c[key] for c in chunks], dim=0 if chunks[0][key].ndim == 1 else 1) for key in chunks[0]}


def _allocated(chunk: Samples, length: int) -> Samples:
    """Empty tensors for ``length`` samples of ``chunk``'s kinds: (length,) for "t" and "index", (B, length, ...)."""
    return {key: value.new_empty((length,) if value.ndim == 1 else (value.shape[0], length, *value.shape[2:]))
            for key, value in chunk.items()}


def _written(buffers: Samples, chunk: Samples, start: int) -> Samples:
    """``chunk`` copied into ``buffers`` from sample ``start`` on; the views of the buffers' first samples up to its
    end."""
    end = start + chunk["t"].numel()
    views = {}
    for key, buffer in buffers.items():
        if buffer.ndim == 1:
            buffer[start:end] = chunk[key]
            views[key] = buffer[:end]
        else:
            buffer[:, start:end] = chunk[key]
            views[key] = buffer[:, :end]
    return views


class SampleStore:
    """``expected``: the samples the run will send, where known. Where the store keeps every one, they are copied
    into buffers of that length as they come, and :meth:`samples` is a view of them, where the chunks were joined
    at the end: a 1024-run WMR batch's ``simulate`` peaks at 1.21 GB of memory against 1.43 GB, and takes 4.15
    against 4.32 s (medians of three, alternating)."""

    def __init__(self, max_samples: int | None = None, expected: int | None = None):
        if max_samples is not None:
            max_samples = check_count("max_samples", max_samples, minimum=3)
        self.max_samples = max_samples
        # buffers where every expected sample will be kept (a longer run is decimated: its chunks are joined then)
        keeps_all = expected is not None and (max_samples is None or expected <= max_samples - 1)
        self._capacity = expected if keeps_all else None
        self._buffers: Samples | None = None
        self.stride = 1  # the store keeps the samples whose running index is a multiple of it
        self.seen = 0  # samples received
        self._chunks: list[Samples] = []  # kept samples, each chunk with its running indices under "index"
        self._kept = 0
        self._last: Samples | None = None  # the latest sample, kept whatever the stride

    def append(self, chunk: Samples) -> None:
        """Keep ``chunk``'s samples (every ``stride``-th, by running index). The new state is computed first and set
        in one statement, so that a Ctrl-C inside leaves the store as it was or with the chunk, never half of it."""
        count = chunk["t"].numel()
        if not count:
            return
        index = torch.arange(self.seen, self.seen + count)
        last = _take(chunk, torch.tensor([count - 1])) | {"index": index[-1:]}
        chunks, kept = self._chunks, self._kept
        buffers = self._buffers  # where it is not None, _chunks is the one view of what it holds
        indexed = chunk | {"index": index}
        if self._capacity is not None and kept + count <= self._capacity and (buffers is not None or not chunks):
            # written past what the store holds, so a Ctrl-C in the copy leaves the store as it was
            buffers = _allocated(indexed, self._capacity) if buffers is None else buffers
            chunks, kept = [_written(buffers, indexed, kept)], kept + count
        elif self.stride == 1:  # every sample kept: no copy
            chunks, kept, buffers = chunks + [indexed], kept + count, None
        else:
            keep = index % self.stride == 0
            if keep.any():
                chunks, kept = chunks + [_take(chunk, keep) | {"index": index[keep]}], kept + int(keep.sum())
        stride = self.stride
        if self.max_samples is not None and kept > self.max_samples - 1:  # room for the last sample
            chunks, kept, stride = self._decimated(chunks, kept, stride)
            buffers = None
        self._chunks, self._kept, self.stride, self.seen, self._last = chunks, kept, stride, self.seen + count, last
        self._buffers = buffers

    def _decimated(self, chunks: list[Samples], kept: int, stride: int) -> tuple[list[Samples], int, int]:
        """The chunks as one, the stride doubled until at most max_samples - 1 are kept."""
        merged = _cat(chunks)
        while kept > self.max_samples - 1:
            stride *= 2
            keep = merged["index"] % stride == 0
            merged = _take(merged, keep)
            kept = int(keep.sum())
        return [merged], kept, stride

    def state_dict(self) -> dict:
        """What the store holds (its chunks are never changed in place, so a shallow copy is a copy)."""
        chunks = self._chunks
        if self._buffers is not None:  # a view saves its whole buffer (torch.save): the samples so far, copied
            chunks = [{key: value.clone() for key, value in chunk.items()} for chunk in chunks]
        return {"stride": self.stride, "seen": self.seen, "chunks": list(chunks), "kept": self._kept,
                "last": self._last}

    def load_state_dict(self, state: dict) -> None:
        self.stride, self.seen, self._kept = int(state["stride"]), int(state["seen"]), int(state["kept"])
        self._chunks, self._last, self._buffers = list(state["chunks"]), state["last"], None

    def samples(self) -> Samples:
        """Every kept sample in time order, the latest included; {} before the first."""
        if self._last is None:
            return {}
        chunks = self._chunks
        if not chunks or int(chunks[-1]["index"][-1]) != int(self._last["index"][0]):
            chunks = chunks + [self._last]
        out = _cat(chunks)
        del out["index"]
        return out
