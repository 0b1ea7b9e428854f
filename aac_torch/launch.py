"""The ``aac-run`` entry point: answers Ctrl-C and SIGTERM from its first instant, before the heavy imports.

An interruption before a run folder exists (imports, composition) ends with one line and exit status 130; once the
run has started, the app records it in the run's metrics.json (status "interrupted") and exits 130 too."""

from __future__ import annotations

import time

STARTED = time.perf_counter()  # the start of the import phase (aac_torch/timings.py): before anything heavy

import os  # noqa: E402
import sys  # noqa: E402

from aac_torch.interrupts import interrupt_on_sigterm  # noqa: E402


def _exit_interrupted() -> None:
    """Exit with status 130 at once. A KeyboardInterrupt that escaped code run by ``exec`` (dataclasses and torch
    build classes that way while they import) marks CPython 3.11, which then ends the process with SIGINT at exit
    (status -2) whatever the code given to sys.exit; ``os._exit`` skips that, after the output is flushed."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)


def main() -> None:
    interrupt_on_sigterm()
    try:
        from aac_torch.cli import main as app  # noqa: PLC0415 - after the handler: torch and Hydra import slowly

        app()
    except KeyboardInterrupt:
        try:
            print("aac-run: interrupted", file=sys.stderr)
        finally:
            _exit_interrupted()
    except SystemExit as exit_:  # the app's own exit after an interrupted run: its outputs are written
        if exit_.code == 130:
            _exit_interrupted()
        raise
