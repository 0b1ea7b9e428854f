"""The entry points ``aac-run``, ``aac-figures`` and ``aac-summarize``: they answer Ctrl-C and SIGTERM from their
first instant, before the heavy imports.

An interruption before a run folder exists (imports, composition) ends with one line and exit status 130; once the
run has started, the app records it in the run's metrics.json (status "interrupted") and exits 130 too."""

from __future__ import annotations

import time

STARTED = time.perf_counter()  # the start of the import phase (aac_torch/timings.py): before anything heavy

import importlib  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402

from aac_torch.interrupts import exit_on_interrupt, exit_on_signals, interrupt_on_signals  # noqa: E402
from aac_torch.sweep_children import release_semaphores  # noqa: E402


def _exit_interrupted() -> None:
    """Exit with status 130 at once. A KeyboardInterrupt that escaped code run by ``exec`` (dataclasses and torch
    build classes that way while they import) marks CPython 3.11, which then ends the process with SIGINT at exit
    (status -2) whatever the code given to sys.exit; ``os._exit`` skips that, after the output is flushed."""
    release_semaphores()  # a joblib sweep's
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(130)


def _interrupted(program: str = "aac-run") -> None:
    """One line, then status 130 (:func:`_exit_interrupted`), even if the line is cut short by a second signal: an
    interruption before the app (nothing is written yet), after it (everything is) or that the app let through."""
    try:
        print(f"{program}: interrupted", file=sys.stderr)
    finally:
        _exit_interrupted()


def _quick_exit_allowed(arguments: list[str]) -> bool:
    """Whether the process may end with ``os._exit`` once the app has returned: a single run, or a sweep whose every
    job ran in this process under Hydra's basic sweeper (:func:`aac_torch.cli.nothing_left_at_exit`); not another
    sweep (a launcher's workers and a sweeper's storage finish at the interpreter's exit), nor under a profiler or
    tracer (cProfile writes its report after the app returns), nor where ``AAC_FULL_EXIT=1`` asks for the
    interpreter's full exit."""
    if sys.getprofile() or sys.gettrace() or os.environ.get("AAC_FULL_EXIT") == "1":
        return False
    if {"-m", "--multirun"} & set(arguments):
        from aac_torch.cli import nothing_left_at_exit  # noqa: PLC0415 - the app's module, imported already

        return nothing_left_at_exit()
    return True


def _quick_exit(code: object) -> None:
    """End a finished single run now, with exit status ``code`` (0 for None): its outputs are written and closed,
    and the logs and standard streams are flushed here, so the interpreter's own teardown (torch's finalizers alone
    take about 0.4 s) is skipped. A code that is not a number (a message) leaves it to ``sys.exit``."""
    if code is not None and not isinstance(code, int):
        raise SystemExit(code)
    import logging  # noqa: PLC0415 - imported by the app already

    logging.shutdown()  # Hydra's job log (cli.log) and any other handler, as the interpreter's exit would
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a reader that left (`aac-run | head`), a closed stream: nothing to keep
            pass
    os._exit(code or 0)


def main() -> None:
    interrupt_on_signals()
    try:
        with exit_on_interrupt(_interrupted):  # nothing is written yet: out at once
            from aac_torch.cli import main as app  # noqa: PLC0415 - after the handler: torch and Hydra import slowly

        app()
    except KeyboardInterrupt:
        _interrupted()
    except SystemExit as exit_:  # the app's own exit after an interrupted run: its outputs are written
        if exit_.code == 130:
            _exit_interrupted()
        _finishing(exit_.code)
        raise
    except Exception as error:  # noqa: BLE001 - one that the app did not report: one line, never a traceback
        _unreported(error)
    _finishing(0)


def _unreported(error: Exception) -> None:
    """An error that came out of the app (a launcher's or a sweeper's, such as joblib's when a worker was killed):
    one line on stderr and status 1 (:func:`aac_torch.cli.report_unexpected`; before, a traceback of 50 lines), or
    under HYDRA_FULL_ERROR=1, the debug switch, the traceback. A Ctrl-C or SIGTERM meanwhile (the report waits for a
    submitit sweep's other jobs) is an interrupt."""
    cli = sys.modules.get("aac_torch.cli")
    if os.environ.get("HYDRA_FULL_ERROR") == "1" or cli is None:  # the debug switch, or the app never imported
        raise error
    try:
        code = cli.report_unexpected(error)
    except KeyboardInterrupt:
        _interrupted()
    _finishing(code)
    sys.exit(code)


def _finishing(code: object) -> None:
    """The app has returned with ``code``: its outputs are written. A Ctrl-C or SIGTERM from here on ends the process
    at once with status 130 (the exit that follows has nothing of the run's to keep); a single run, or a sweep that
    left nothing behind, ends now (:func:`_quick_exit`), the others through the interpreter's exit."""
    exit_on_signals(_interrupted)
    if _quick_exit_allowed(sys.argv[1:]):
        _quick_exit(code)


def _tool(program: str, module: str) -> None:
    """The entry point ``program``, ``module``'s ``main()`` (which returns the exit status), answering Ctrl-C and
    SIGTERM as ``aac-run`` does, from its first instant: during its imports (torch, matplotlib) at once, then as
    a KeyboardInterrupt that leaves each file it was writing whole or absent, and during the exit at once; one line
    and status 130 each time, never a traceback (before: a traceback, status 1 or -2). The work done, it ends with
    ``os._exit`` (:func:`_quick_exit`): after sys.exit, CPython's teardown put back the default SIGINT handler, and a
    Ctrl-C then killed the process (status -2, no line)."""
    interrupt_on_signals()
    try:
        with exit_on_interrupt(lambda: _interrupted(program)):
            tool = importlib.import_module(module).main
        code = tool()
    except KeyboardInterrupt:
        _interrupted(program)
    except SystemExit as exit_:  # the parser's: bad arguments (2), --help (0)
        code = exit_.code
    exit_on_signals(lambda: _interrupted(program))
    if _quick_exit_allowed([]):  # not under a profiler or tracer, nor AAC_FULL_EXIT=1
        _quick_exit(code)
    sys.exit(code)


def figures() -> None:
    """``aac-figures`` (:func:`aac_torch.redraw.main`)."""
    _tool("aac-figures", "aac_torch.redraw")


def summarize() -> None:
    """``aac-summarize`` (:func:`aac_torch.summarize.main`)."""
    _tool("aac-summarize", "aac_torch.summarize")
