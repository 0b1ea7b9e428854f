"""The ``aac-run`` entry point: answers Ctrl-C and SIGTERM from its first instant, before the heavy imports.

An interruption before a run folder exists (imports, composition) ends with one line and exit status 130; once the
run has started, the app records it in the run's metrics.json (status "interrupted") and exits 130 too."""

from __future__ import annotations

import signal
import sys
import threading


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def interrupt_on_sigterm() -> None:
    """SIGTERM (a scheduler's kill, a timeout) ends a run like Ctrl-C: cleanly, with its partial outputs. Only in the
    main thread (a launcher may run jobs in threads; signals reach the main one)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _interrupt)


def main() -> None:
    interrupt_on_sigterm()
    try:
        from aac_torch.cli import main as app  # noqa: PLC0415 - after the handler: torch and Hydra import slowly

        app()
    except KeyboardInterrupt:
        try:
            print("aac-run: interrupted", file=sys.stderr)
        finally:
            sys.exit(130)
