"""A folder of its own for every run and every sweep, even for two started within the same second; and a folder
that one run at a time writes."""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path
from typing import Iterator

from aac_torch.errors import ConfigError

from omegaconf import OmegaConf

_claimed: dict[str, str] = {}


def unique_run_dir(path: str) -> str:
    """``path``, or ``path_1``, ``path_2``, ... if taken: the folder is created here, atomically, so a concurrent run
    or sweep cannot claim it too. Memoised per process, as Hydra resolves ``hydra.run.dir`` more than once, and in
    the config's resolver cache, which Hydra copies into every job's config: a launcher's worker process (joblib,
    submitit) reads the sweep folder its parent claimed instead of claiming another."""
    if path not in _claimed:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        candidate, suffix = path, 0
        while True:
            try:
                os.mkdir(candidate)
                break
            except FileExistsError:
                suffix += 1
                candidate = f"{path}_{suffix}"
        _claimed[path] = candidate
    return _claimed[path]


def register() -> None:
    if not OmegaConf.has_resolver("aac_unique_dir"):
        OmegaConf.register_new_resolver("aac_unique_dir", unique_run_dir, use_cache=True)


class FolderInUse(ConfigError):
    """A run folder that another run is writing now (:func:`written_by_this_run`): the one who asked writes
    nothing there, not even its failure."""


@contextlib.contextmanager
def written_by_this_run(folder: Path) -> Iterator[None]:
    """Within the block, ``folder`` (made if need be) is this run's alone: a second run, or a resume, of another
    process that asks for it while this one writes it is refused (:class:`FolderInUse`, on ``output_dir``). Two runs in
    one folder at once left a folder mixed from both (one's metrics, the other's record), or one's files half
    written. The lock is the folder's own (flock on it, no file of its own), released when the block ends or the
    process dies."""
    folder.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(folder, os.O_RDONLY)
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FolderInUse("output_dir", "a folder that no other run is writing now (one is: wait for it, or "
                              "give another folder)", str(folder)) from None
        except OSError:  # a file system without locks (some FUSE mounts): the run goes on, unguarded
            pass
        yield
    finally:
        os.close(descriptor)  # the lock goes with it
