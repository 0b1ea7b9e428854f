"""How much memory the machine has, and a refusal before a run asks for more than that.

A run sized past the machine (``batch.size=1000000000``, a grid of 10^9 RBF centres) would otherwise allocate until
the OOM killer ends it, with no message and no metrics.json. :func:`require` turns it into a one-line ConfigError
before anything big exists. The estimates it is given are rough (a factor of two either way): it refuses what
cannot fit, it does not promise that what passes fits.
"""

from __future__ import annotations

import os

import torch

from aac_torch.errors import ConfigError

GIB = 2 ** 30


def available_bytes(device: torch.device | str | None = None) -> int | None:
    """The memory a run can still take: a CUDA device's free memory, else the machine's (Linux's MemAvailable in
    /proc/meminfo, else the free pages of os.sysconf); None where neither can be read (then nothing is refused)."""
    device = torch.device(device) if device is not None else torch.device("cpu")
    if device.type == "cuda":
        try:
            return int(torch.cuda.mem_get_info(device)[0])
        except (RuntimeError, AssertionError):  # no driver, or a device of another process's making
            return None
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024  # in kB
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def require(nbytes: float, key: str, got: object, what: str = "a run",
            device: torch.device | str | None = None) -> None:
    """Raise a ConfigError on ``key`` (the value there: ``got``) when ``nbytes`` exceed the memory available
    (:func:`available_bytes`): ``key: expected a run that fits in memory (about 1.2e+03 GiB needed, 20 GiB
    available), got 1000000000``. Nothing is refused where the available memory is unknown."""
    available = available_bytes(device)
    if available is None or nbytes <= available:
        return
    where = "" if device is None or torch.device(device).type == "cpu" else f" of {device}"
    raise ConfigError(key, f"{what} that fits in memory{where} (about {nbytes / GIB:.2g} GiB needed, "
                      f"{available / GIB:.2g} GiB available)", got)
