"""torch's process-wide settings: the default dtype changed only for as long as a block needs it, and the thread
count that the CLI sets for a run."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import torch

from aac_torch.errors import ConfigError

DEFAULT_THREADS = torch.get_num_threads()  # torch's own choice, before anything changes it
AUTO_THREADS_STATE = 16384  # threads: auto uses all of torch's threads for a batched state of this many numbers


@contextmanager
def default_dtype(dtype: torch.dtype) -> Iterator[None]:
    """torch's default dtype is ``dtype`` inside the block and what it was before after it."""
    previous = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield
    finally:
        torch.set_default_dtype(previous)


MAX_THREADS = 1024  # more than any machine we run on; torch.set_num_threads(10**6) crashes the process at exit


def set_threads(setting: int | str, state_numbers: int) -> None:
    """torch's intra-op threads for a run (the ``threads`` key): a number (0: torch's default), or ``auto``: one
    thread for a state of fewer than AUTO_THREADS_STATE numbers, where the ops are too small for threads to pay (the
    WMR paper run: 1.29 s with one, 1.37 s with two on 2 idle cores), and all of torch's for a large batch (the
    1024-run WMR batch, 55k numbers: 12.7 -> 10.5 s; the 256-run IBVS batch, 353k: 21.3 -> 15.6 s).

    A process setting, for the CLI and the benchmarks to call: ``aac_torch.build`` and ``aac_torch.run`` never
    change it."""
    if setting == "auto":
        setting = 1 if state_numbers < AUTO_THREADS_STATE else 0
    elif isinstance(setting, bool) or not isinstance(setting, int) or not 0 <= setting <= MAX_THREADS:
        raise ConfigError("threads", f"auto or an integer in [0, {MAX_THREADS}]", setting)
    torch.set_num_threads(setting or DEFAULT_THREADS)
