"""Ctrl-C and SIGTERM as one event, a KeyboardInterrupt, and the short writes that must not be cut in two; in a
sweep's job process, the signals as its job answers them (the processes themselves: :mod:`aac_torch.sweep_children`).

Standard library only: the ``aac-run`` launcher installs its handler before the heavy imports."""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Callable, Iterator

from aac_torch.sweep_children import job_process, park, stop_children

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_ARRIVED: list[int] = []  # every Ctrl-C and SIGTERM that the handlers here have seen, in order
_IN_JOB: list[bool] = []  # in a joblib worker: a job runs now (sweep_job)


def _interrupt(signum, frame):
    _ARRIVED.append(signum)
    stop_children()
    raise KeyboardInterrupt


def interrupt_on_signals() -> None:
    """SIGTERM (a scheduler's kill, a timeout) ends a run like Ctrl-C: cleanly, with its partial outputs; and both are
    recorded as they arrive (:func:`interrupts_kept`). Only in the main thread (a launcher may run jobs in threads;
    signals reach the main one); a Ctrl-C that is ignored (a shell's background job) stays ignored. A sweep's job
    process answers them as :func:`_stop_job_process` says (submitit sets its own SIGTERM handler as a job starts)."""
    if threading.current_thread() is not threading.main_thread():
        return
    handler = _stop_job_process if job_process() else _interrupt
    signal.signal(signal.SIGTERM, handler)
    if signal.getsignal(signal.SIGINT) in (signal.default_int_handler, _stop_job_process):
        signal.signal(signal.SIGINT, handler)
    if handler is _stop_job_process:  # started with them blocked (blocked_in_children): they reach the job now
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def _stop_job_process(signum, frame):
    """Ctrl-C or SIGTERM in a sweep's job process. The first interrupts the job, which records it and writes its
    outputs; the later ones are copies (the process group's and the forward of the sweep's process, or of submitit's
    controller), ignored so that those outputs are written whole. A joblib worker between jobs stops at once
    (:func:`~aac_torch.sweep_children.park`); a submitit process whose job has not started yet ends before it does."""
    if _ARRIVED:
        return
    _ARRIVED.append(signum)
    if _IN_JOB or job_process() == "submitit":
        raise KeyboardInterrupt
    park()


@contextlib.contextmanager
def sweep_job() -> Iterator[None]:
    """Around a job (aac_torch.cli's task function). In a joblib worker, a Ctrl-C or SIGTERM interrupts the job while
    it runs; and after a job that was interrupted, whatever it raised, the worker stops
    (:func:`~aac_torch.sweep_children.park`) instead of handing loky the KeyboardInterrupt and taking the next job.
    Elsewhere it does nothing."""
    if job_process() != "loky":
        yield
        return
    _IN_JOB.append(True)
    try:
        yield
    finally:
        _IN_JOB.clear()
        if _ARRIVED:
            park()


@contextlib.contextmanager
def interrupts_kept() -> Iterator[None]:
    """An interrupt that a library turned into an error of its own comes out of the block as the KeyboardInterrupt it
    was. Measured: a SIGTERM while Hydra composed the config left OmegaConf as an AttributeError ('NoneType' object
    has no attribute '_invalidate_flags_cache'), which the CLI then reported as a config error, exit 2."""
    mark = len(_ARRIVED)
    try:
        yield
    except Exception as error:
        if len(_ARRIVED) > mark:
            raise KeyboardInterrupt from error
        raise


@contextlib.contextmanager
def held_interrupts(noted: Callable[[], None] | None = None) -> Iterator[None]:
    """Ctrl-C and SIGTERM wait until the block has run (a metrics.json that records an interruption is written
    whole, even under a second Ctrl-C), then interrupt as usual: a KeyboardInterrupt once the block is done; a
    signal calls ``noted()`` as it arrives, where given (the J* solve ends its callbacks then). Outside the main
    thread, where signals cannot be handled, the block runs as it is; so does it in a sweep's job process whose job
    is interrupted already, where the later signals are copies, ignored (:func:`_stop_job_process`)."""
    if threading.current_thread() is not threading.main_thread() or (_ARRIVED and job_process()):
        yield
        return
    received: list[int] = []
    # a signal ignored (a shell's background job) stays ignored; one handled outside Python (None) is left alone
    previous = {number: signal.getsignal(number) for number in _SIGNALS}
    held = {number: handler for number, handler in previous.items() if handler not in (signal.SIG_IGN, None)}
    def hold(signum, frame):
        received.append(signum)
        if noted is not None:
            noted()

    for number in held:
        signal.signal(number, hold)
    try:
        yield
    finally:
        for number, handler in held.items():
            signal.signal(number, handler)
    if received:
        _ARRIVED.extend(received)
        raise KeyboardInterrupt


def exit_on_signals(exit_now) -> dict:
    """From now on, Ctrl-C and SIGTERM call ``exit_now()`` at once instead of raising a KeyboardInterrupt: for the
    interpreter's own exit after the app has returned, where a KeyboardInterrupt would come out of an exit handler as
    a traceback, and a SIGTERM once the interpreter has put back the default handlers killed the process (status
    -15, measured: a sweep's slow exit takes 0.4 s). A signal that is ignored (a shell's background job) or handled
    outside Python stays so. Returns the handlers they had; in a thread other than the main one it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    previous = {number: signal.getsignal(number) for number in _SIGNALS}
    for number, handler in previous.items():
        if handler not in (signal.SIG_IGN, None):
            signal.signal(number, lambda signum, frame: exit_now())
    return previous


@contextlib.contextmanager
def exit_on_interrupt(exit_now) -> Iterator[None]:
    """:func:`exit_on_signals` while the block runs: for the imports before a run exists, where there is nothing to
    keep, and where an exception raised in the middle of a library's import can be swallowed by it (numpy half
    imported: measured, 3 of 8 signals 0.34 to 0.36 s into `aac-run`, which then failed or ran to its end).
    Handlers as before after the block."""
    previous = exit_on_signals(exit_now)
    try:
        yield
    finally:
        for number, handler in previous.items():
            if handler not in (signal.SIG_IGN, None):
                signal.signal(number, handler)


if job_process() and threading.current_thread() is threading.main_thread():
    # a sweep's job process imports this module as it unpickles its first job, before torch: its Ctrl-C and SIGTERM,
    # blocked since it started (blocked_in_children), are answered from here on
    interrupt_on_signals()
