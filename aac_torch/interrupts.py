"""Ctrl-C and SIGTERM as one event, a KeyboardInterrupt, and the short writes that must not be cut in two; and a
sweep whose jobs run in other processes (joblib's workers, submitit's local jobs) stopped as one run is.

Standard library only: the ``aac-run`` launcher installs its handler before the heavy imports."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Iterator

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_ARRIVED: list[int] = []  # every Ctrl-C and SIGTERM that the handlers here have seen, in order
# a sweep's job processes, by the module they run as __main__: a joblib (loky) worker runs jobs one after another, a
# submitit process (a local one: job_process) one
_JOB_PROCESSES = {"joblib.externals.loky.backend.popen_loky_posix": "loky", "submitit.core._submit": "submitit"}
_SWEEP_CHILD = "AAC_SWEEP_CHILD"  # in the environment of the processes that aac-run starts for its sweep's jobs
# the children of a sweep's own process that run its jobs, by their command line: joblib's workers, submitit's local
# controllers (each starts one job's process and ends with it)
_CHILDREN = {"joblib.externals.loky.backend.popen_loky_posix": "loky", "submitit.local._local": "submitit"}
_ENDED = {"loky": "TtZX", "submitit": "ZX"}  # /proc states of a child done with its job: stopped (_park) or ended
_STOP_WAIT_S = 60.0  # the longest a sweep's process waits for its children to write their jobs' outputs
_IN_JOB: list[bool] = []  # in a joblib worker: a job runs now (sweep_job)
_WAITING: list[bool] = []  # in a sweep's process: it waits for its children (_stop_children)
_STARTED: list[bool] = []  # in a sweep's process: it has started children for its jobs (blocked_in_children)


def _interrupt(signum, frame):
    _ARRIVED.append(signum)
    _stop_children()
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


def job_process() -> str | None:
    """"loky" in a joblib worker of an aac-run sweep, "submitit" in a submitit job's process of one (on this
    machine: :func:`blocked_in_children` marks them), None elsewhere (a run, a sweep's own process, the workers of a
    pool of one's own): by the module that the process runs as ``__main__``."""
    if os.environ.get(_SWEEP_CHILD) != "1":
        return None
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return _JOB_PROCESSES.get(getattr(spec, "name", None))


def _stop_job_process(signum, frame):
    """Ctrl-C or SIGTERM in a sweep's job process. The first interrupts the job, which records it and writes its
    outputs; the later ones are copies (the process group's and the forward of the sweep's process, or of submitit's
    controller), ignored so that those outputs are written whole. A joblib worker between jobs stops at once
    (:func:`_park`); a submitit process whose job has not started yet ends before it does."""
    if _ARRIVED:
        return
    _ARRIVED.append(signum)
    if _IN_JOB or job_process() == "submitit":
        raise KeyboardInterrupt
    _park()


def _park() -> None:
    """A joblib worker done with its job (it recorded the interruption and wrote the outputs), or between jobs, stops
    itself (SIGSTOP) for the sweep's process to kill: it does not take the next job that loky has queued for it, and
    it does not end, since loky kills every worker as soon as one ends, one that still writes included (measured: a
    Ctrl-C left checkpoint.pt.tmp and trajectory.npz.tmp.npz). The sweep's process sees it stopped
    (:func:`_stop_children`). Continued by anyone else, it ends."""
    release_semaphores()  # tqdm's lock, one per worker
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os.kill(os.getpid(), signal.SIGSTOP)
    os._exit(130)


def release_semaphores() -> None:
    """The named semaphores of this process (a joblib sweep's queues' locks, tqdm's lock in a joblib worker),
    unlinked as the interpreter's exit would, by their multiprocessing finalizers: a process that ends with
    ``os._exit`` or SIGKILL left them to the resource trackers, which printed four lines of warnings ("leaked
    semlock objects") after ``aac-run: interrupted``. Only where joblib is imported; a signal meanwhile cuts it
    short."""
    if "joblib.externals.loky.backend" in sys.modules and "multiprocessing.util" in sys.modules:
        with contextlib.suppress(BaseException):  # the exit goes on, whatever happens here
            sys.modules["multiprocessing.util"]._run_finalizers(0)


@contextlib.contextmanager
def sweep_job() -> Iterator[None]:
    """Around a job (aac_torch.cli's task function). In a joblib worker, a Ctrl-C or SIGTERM interrupts the job while
    it runs; and after a job that was interrupted, whatever it raised, the worker stops (:func:`_park`) instead of
    handing loky the KeyboardInterrupt and taking the next job. Elsewhere it does nothing."""
    if job_process() != "loky":
        yield
        return
    _IN_JOB.append(True)
    try:
        yield
    finally:
        _IN_JOB.clear()
        if _ARRIVED:
            _park()


def _children() -> dict[int, str]:
    """This process's children that run a sweep's jobs (``_CHILDREN``) and answer SIGTERM, pid -> kind, from /proc
    (Linux; none elsewhere, where a sweep stops as it did). A joblib worker that does not answer it has run no job
    (aac_torch sets its handler as the worker takes its first), and has nothing to write: it is left to joblib,
    which kills it (a SIGTERM would kill it now, and loky then the others)."""
    found = {}
    with contextlib.suppress(OSError):
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit():
                continue
            _, parent, caught = _status(int(entry.name))
            if parent != os.getpid() or not caught >> (signal.SIGTERM - 1) & 1:
                continue
            with contextlib.suppress(OSError):
                command = map(os.fsdecode, Path(entry.path, "cmdline").read_bytes().split(b"\0"))
                kind = next((_CHILDREN[word] for word in command if word in _CHILDREN), None)
                if kind is not None:
                    found[int(entry.name)] = kind
    return found


def _status(pid: int) -> tuple[str, int, int]:
    """A process's state letter, parent pid and mask of the signals it catches, from /proc/<pid>/status; ("X", 0,
    0) for one that is gone."""
    try:
        fields = dict(line.split(":\t", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                      if ":\t" in line)
        return fields["State"][:1], int(fields["PPid"]), int(fields["SigCgt"], 16)
    except (OSError, KeyError, ValueError):
        return "X", 0, 0


def _stop_children() -> None:
    """A sweep whose jobs run in children of this process (joblib's workers, submitit's local jobs) stops as one run
    does: each running job records its interruption and writes its outputs before this process, and joblib with it,
    ends. Each child gets a SIGTERM (a second one where the process group had the signal: a job answers the first;
    submitit's controller forwards it to its job), a worker that takes its first job meanwhile too, and this process
    waits until each is done (stopped, :func:`_park`, or ended), at most _STOP_WAIT_S. A second Ctrl-C or SIGTERM
    ends the wait (its KeyboardInterrupt comes out of it). Only for the children it started as a sweep's
    (:func:`blocked_in_children`): others do not stop to be waited for."""
    if _WAITING or not _STARTED or not _children():
        return
    _WAITING.append(True)
    try:
        _wait_for_children(_STOP_WAIT_S, stop=True)
    finally:
        _WAITING.clear()


def wait_for_children() -> None:
    """Until every child of this process that runs a sweep's job is done with it (:func:`_stop_children`'s test):
    the other jobs of a submitit sweep, which go on after one of them died. A Ctrl-C or SIGTERM meanwhile stops them
    as it would have during the sweep."""
    _wait_for_children(None, stop=False)


def _wait_for_children(timeout_s: float | None, stop: bool) -> None:
    """Until the children of :func:`_children` are done with their jobs, or ``timeout_s`` has passed; with ``stop``
    each gets a SIGTERM first, once."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    stopped: set[int] = set()
    while True:
        children = _children()
        for pid in set(children) - stopped if stop else set():
            stopped.add(pid)
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        if all(_status(pid)[0] in _ENDED[kind] for pid, kind in children.items()):
            return
        if deadline is not None and time.monotonic() > deadline:
            return
        time.sleep(0.02)


@contextlib.contextmanager
def blocked_in_children(numbers: tuple[int, ...]) -> Iterator[None]:
    """Within the block, the processes that this one starts (joblib's workers, submitit's controllers and, from
    those, its jobs) begin with the signals ``numbers`` blocked, as a blocked signal stays blocked across fork and
    exec: one that comes while such a process starts waits, instead of killing it (a joblib worker then, and loky
    kills the others), until aac_torch unblocks it there (:func:`interrupt_on_signals`), or for good in a submitit
    controller, whose Ctrl-C printed a KeyboardInterrupt's traceback. This process's main thread blocks them, and a
    thread of its own takes them: their handlers still run in the main thread, at its next instruction (within 10 ms
    in joblib's wait, 1 s in submitit's). Those processes get ``AAC_SWEEP_CHILD=1`` (:func:`job_process`)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    ready, done = threading.Event(), threading.Event()

    def take() -> None:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, numbers)
        ready.set()
        done.wait()

    threading.Thread(target=take, name="aac-signals", daemon=True).start()
    ready.wait()
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, numbers)
    os.environ[_SWEEP_CHILD] = "1"
    _STARTED.append(True)
    try:
        yield
    finally:
        os.environ.pop(_SWEEP_CHILD, None)
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
        done.set()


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
def held_interrupts() -> Iterator[None]:
    """Ctrl-C and SIGTERM wait until the block has run (a metrics.json that records an interruption is written
    whole, even under a second Ctrl-C), then interrupt as usual: a KeyboardInterrupt once the block is done. Outside
    the main thread, where signals cannot be handled, the block runs as it is; so does it in a sweep's job process
    whose job is interrupted already, where the later signals are copies, ignored (:func:`_stop_job_process`)."""
    if threading.current_thread() is not threading.main_thread() or (_ARRIVED and job_process()):
        yield
        return
    received: list[int] = []
    # a signal ignored (a shell's background job) stays ignored; one handled outside Python (None) is left alone
    previous = {number: signal.getsignal(number) for number in _SIGNALS}
    held = {number: handler for number, handler in previous.items() if handler not in (signal.SIG_IGN, None)}
    for number in held:
        signal.signal(number, lambda signum, frame: received.append(signum))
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
