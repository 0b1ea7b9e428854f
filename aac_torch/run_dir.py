"""A folder of its own for every run and every sweep, even for two started within the same second."""

from __future__ import annotations

import os
from pathlib import Path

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
