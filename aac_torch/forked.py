"""Independent pieces of work done at once in forked processes: the figures of a run, which matplotlib draws on one
core at a time, take the others.

A forked child starts with everything the parent has built (the samples, the figures' context) at no cost, and hands
back only what each piece returns, pickled through a pipe. Where fork is not safe or not there (other platforms than
Linux, one core), the pieces run here, one after the other: the results are the same.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import warnings
from typing import Callable, Sequence, TypeVar

Result = TypeVar("Result")


def usable_processes(wanted: int) -> int:
    """How many of ``wanted`` processes can work at once here: 1 without fork (not Linux) or with one core."""
    if wanted <= 1 or not sys.platform.startswith("linux"):
        return 1
    return max(1, min(wanted, len(os.sched_getaffinity(0))))


def at_once(pieces: Sequence[Callable[[], Result]], processes: int) -> list[Result]:
    """``[piece() for piece in pieces]``, with the pieces shared round robin between this process and
    ``usable_processes(processes) - 1`` forked children.

    The pieces must not use torch (a fork does not carry torch's thread pools) nor anything another thread holds.
    An exception of a piece is raised here, after every child has ended; on an exception or an interrupt here
    (Ctrl-C, SIGTERM) the children are killed, so none outlives the call.
    """
    count = min(usable_processes(processes), len(pieces))
    if count <= 1:
        return [piece() for piece in pieces]
    sys.stdout.flush()
    sys.stderr.flush()
    children = []  # (pid, the pipe's reading end, the indices of its pieces)
    try:
        for child in range(1, count):
            indices = list(range(child, len(pieces), count))
            children.append((*_fork([pieces[i] for i in indices]), indices))
        results: list = [None] * len(pieces)
        for i in range(0, len(pieces), count):
            results[i] = pieces[i]()
        while children:
            pid, reading, indices = children.pop(0)
            for i, result in zip(indices, _collected(pid, reading)):
                results[i] = result
        return results
    finally:
        for pid, reading, _ in children:  # left only by an exception or an interrupt here
            os.close(reading)
            _kill(pid)


def _fork(pieces: list[Callable[[], Result]]) -> tuple[int, int]:
    reading, writing = os.pipe()
    with warnings.catch_warnings():  # python >= 3.12 warns of threads in the parent: the pieces use none of theirs
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid:
        os.close(writing)
        return pid, reading
    os.close(reading)  # the child: its pieces, their results (or the exception) back, and out without clean-up
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # a Ctrl-C reaches the process group: the child just ends
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    status = 0
    try:
        message = pickle.dumps(("ok", [piece() for piece in pieces]))
    except BaseException as error:  # noqa: BLE001 - every failure goes back to the parent, which raises it
        status = 1
        message = _pickled_error(error)
    try:
        with os.fdopen(writing, "wb") as pipe:
            pipe.write(message)
    finally:
        os._exit(status)  # the parent's atexit handlers, buffers and files are the parent's


def _pickled_error(error: BaseException) -> bytes:
    try:
        return pickle.dumps(("error", error))
    except Exception:  # noqa: BLE001 - an exception that does not pickle goes back as its text
        return pickle.dumps(("error", RuntimeError(f"{type(error).__name__}: {error}")))


def _collected(pid: int, reading: int) -> list:
    """The results of the child ``pid`` (which it ends), or its exception raised; the pipe closed either way."""
    try:
        with os.fdopen(reading, "rb") as pipe:
            message = pipe.read()
    except BaseException:  # an interrupt while waiting for it
        _kill(pid)
        raise
    _, status = os.waitpid(pid, 0)
    if not message:
        raise RuntimeError(f"a forked process ended without its results (wait status {status})")
    kind, value = pickle.loads(message)
    if kind == "error":
        raise value
    return value


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):  # it had ended and been reaped
        pass
