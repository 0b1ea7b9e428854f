"""The processes that run a sweep's jobs (joblib's workers, submitit's local jobs), stopped as one run is: started
with Ctrl-C and SIGTERM blocked until they can answer them, found from /proc, sent the signal and waited for until
each has written its job's outputs. What the signals do is :mod:`aac_torch.interrupts`'s.

Standard library only: a job's process imports it, through aac_torch.interrupts, before the heavy imports."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Iterator

# a sweep's job processes, by the module they run as __main__: a joblib (loky) worker runs jobs one after another, a
# submitit process (a local one: job_process) one
_JOB_PROCESSES = {"joblib.externals.loky.backend.popen_loky_posix": "loky", "submitit.core._submit": "submitit"}
_SWEEP_CHILD = "AAC_SWEEP_CHILD"  # in the environment of the processes that aac-run starts for its sweep's jobs
# the children of a sweep's own process that run its jobs, by their command line: joblib's workers, submitit's local
# controllers (each starts one job's process and ends with it)
_CHILDREN = {"joblib.externals.loky.backend.popen_loky_posix": "loky", "submitit.local._local": "submitit"}
_ENDED = {"loky": "TtZX", "submitit": "ZX"}  # /proc states of a child done with its job: stopped (park) or ended
_STOP_WAIT_S = 60.0  # the longest a sweep's process waits for its children to write their jobs' outputs
_WAITING: list[bool] = []  # in a sweep's process: it waits for its children (stop_children)
_STARTED: list[bool] = []  # in a sweep's process: it has started children for its jobs (blocked_in_children)


def job_process() -> str | None:
    """"loky" in a joblib worker of an aac-run sweep, "submitit" in a submitit job's process of one (on this
    machine: :func:`blocked_in_children` marks them), None elsewhere (a run, a sweep's own process, the workers of a
    pool of one's own): by the module that the process runs as ``__main__``."""
    if os.environ.get(_SWEEP_CHILD) != "1":
        return None
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return _JOB_PROCESSES.get(getattr(spec, "name", None))


def park() -> None:
    """A joblib worker done with its job (it recorded the interruption and wrote the outputs), or between jobs, stops
    itself (SIGSTOP) for the sweep's process to kill: it does not take the next job that loky has queued for it, and
    it does not end, since loky kills every worker as soon as one ends, one that still writes included (measured: a
    Ctrl-C left checkpoint.pt.tmp and trajectory.npz.tmp.npz). The sweep's process sees it stopped
    (:func:`stop_children`). Continued by anyone else, it ends."""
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


def stop_children() -> None:
    """A sweep whose jobs run in children of this process (joblib's workers, submitit's local jobs) stops as one run
    does: each running job records its interruption and writes its outputs before this process, and joblib with it,
    ends. Each child gets a SIGTERM (a second one where the process group had the signal: a job answers the first;
    submitit's controller forwards it to its job), a worker that takes its first job meanwhile too, and this process
    waits until each is done (stopped, :func:`park`, or ended), at most _STOP_WAIT_S. A second Ctrl-C or SIGTERM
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
    """Until every child of this process that runs a sweep's job is done with it (:func:`stop_children`'s test):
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
    kills the others), until aac_torch unblocks it there (:func:`aac_torch.interrupts.interrupt_on_signals`), or
    for good in a submitit controller, whose Ctrl-C printed a KeyboardInterrupt's traceback. This process's main
    thread blocks them, and a thread of its own takes them: their handlers still run in the main thread, at its next
    instruction (within 10 ms in joblib's wait, 1 s in submitit's). Those processes get ``AAC_SWEEP_CHILD=1``
    (:func:`job_process`)."""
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
