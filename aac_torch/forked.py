"""Work done in forked processes: independent pieces at once (:func:`at_once`: the figures of a run, which
matplotlib draws on one core at a time, take the others), and a piece prepared ahead (:class:`Prepared`: the figures'
process imports matplotlib while the run integrates).

A forked child starts with everything the parent has built (the samples, the figures' context) at no cost, and hands
back only what each piece returns, pickled through a pipe. Where fork is not safe or not there (other platforms than
Linux, one core), the pieces run here, one after the other: the results are the same.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import sys
import time
import traceback
import warnings
from typing import Any, Callable, Iterator, Sequence, TypeVar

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
            _kill(pid, _GRACE_S)


class Prepared:
    """A process forked now that runs ``prepare()`` (imports, say) while this one goes on, then waits to do
    ``work(*payload)`` once: :meth:`start` sends the payload (pickled) and returns while ``work`` works, and
    :meth:`result` returns what ``work`` returned, or raises its exception. ``work`` sees the objects of this process
    as they were at the fork. Without fork (see :func:`usable_processes`) ``work`` runs here, in :meth:`result`.
    :meth:`close` (or leaving a ``with`` block) ends a process whose result was not taken, so none outlives its
    caller; the same rules as :func:`at_once` hold for ``work``."""

    def __init__(self, prepare: Callable[[], None], work: Callable[..., Result]):
        self._work, self._pid, self._payload, self._requests = work, None, None, None
        if usable_processes(2) < 2:
            return
        requests, self._requests = os.pipe()
        self._replies, replies = os.pipe()
        self._pid = _forked(lambda: self._serve(prepare, work, requests), closed=(self._requests, self._replies),
                            writing=replies)
        os.close(requests)
        os.close(replies)

    @property
    def pid(self) -> int | None:
        """The forked process's id, until :meth:`result` or :meth:`close` (None: ``work`` runs here)."""
        return self._pid

    @staticmethod
    def _serve(prepare: Callable[[], None], work: Callable[..., Result], requests: int) -> Result:
        prepare()
        with os.fdopen(requests, "rb") as pipe:
            payload = pickle.load(pipe)
        return work(*payload)

    def start(self, *payload: Any) -> None:
        """Send ``work`` its payload: it works on it while this process goes on (once the payload is read)."""
        if self._payload is not None:
            raise RuntimeError("Prepared.start: started already (its work is done once)")
        self._payload = payload
        if self._pid is None:
            return
        requests, self._requests = self._requests, None
        try:
            with os.fdopen(requests, "wb") as pipe:
                pickle.dump(payload, pipe, protocol=pickle.HIGHEST_PROTOCOL)
        except BrokenPipeError:  # the child ended before reading it (its prepare failed): its error comes in result
            pass
        except BaseException:
            self.close()
            raise

    def result(self, *payload: Any) -> Result:
        """What ``work`` returned for ``payload``, sent now, or for the payload given to :meth:`start`."""
        if self._payload is None:
            self.start(*payload)
        elif payload:
            raise RuntimeError("Prepared.result: the payload went to start already")
        if self._pid is None:
            return self._work(*self._payload)
        pid, self._pid = self._pid, None
        return _collected(pid, self._replies)

    def close(self) -> None:
        if self._pid is not None:
            pid, self._pid = self._pid, None
            at_work = self._requests is None  # it has its payload: it may be writing a file, and may remove it (_kill)
            if not at_work:
                os.close(self._requests)
            os.close(self._replies)
            _kill(pid, _GRACE_S if at_work else 0.0)

    def __enter__(self) -> Prepared:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _fork(pieces: list[Callable[[], Result]]) -> tuple[int, int]:
    reading, writing = os.pipe()
    pid = _forked(lambda: [piece() for piece in pieces], closed=(reading,), writing=writing)
    os.close(writing)
    return pid, reading


def _forked(job: Callable[[], Any], closed: Sequence[int], writing: int) -> int:
    """The pid of a child that closes the descriptors ``closed``, runs ``job`` and writes its pickled result (or
    exception) to ``writing``, then ends without the parent's clean-up."""
    sys.stdout.flush()  # what this process printed is not printed again by a child that prints
    sys.stderr.flush()
    # the signals wait while the child starts: the parent's handlers, which it has until it sets its own, would raise
    # in the fork's own hooks (logging's), which print the exception and go on ("Exception ignored in ...")
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM, _STOP})
    with warnings.catch_warnings():  # python >= 3.12 warns of threads in the parent: the children use none of theirs
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        return pid
    # whatever happens from here on (a _STOP while the child reports its own error, measured: aac-figures printed
    # "interrupted" for a figure's error), the child ends here: nothing of it runs the parent's code after the fork
    status = 1
    try:
        for descriptor in closed:
            os.close(descriptor)
        # a Ctrl-C or a scheduler's SIGTERM reaches the whole process group: the parent decides what stops, and ends
        # a child it no longer waits for with _STOP (_kill), which removes the file the child was writing
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(_STOP, _stopped)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a _STOP sent meanwhile arrives here, in the try
        status, message = _outcome(job)
        with os.fdopen(writing, "wb") as pipe:
            pipe.write(message)
    finally:
        os._exit(status)  # the parent's atexit handlers, buffers and files are the parent's; a _STOP prints nothing


def _outcome(job: Callable[[], Any]) -> tuple[int, bytes]:
    """A child's exit status and what it sends back: ``job``'s result pickled (0), or its exception (1). A _STOP
    ends the child wherever it is (:func:`_stopped`): nobody waits for it."""
    try:
        return 0, pickle.dumps(("ok", job()), protocol=pickle.HIGHEST_PROTOCOL)
    except BaseException as error:  # noqa: BLE001 - every failure goes back to the parent, which raises it
        return 1, _pickled_error(error)


def _pickled_error(error: BaseException) -> bytes:
    if hasattr(error, "add_note"):  # python >= 3.11: the child's traceback travels with the exception
        error.add_note("in a forked process:\n" + traceback.format_exc().rstrip())
    try:
        return pickle.dumps(("error", error))
    except Exception:  # noqa: BLE001 - an exception that does not pickle goes back as its text
        return pickle.dumps(("error", RuntimeError(f"{type(error).__name__}: {error}")))


class ProcessDied(RuntimeError):
    """A forked process ended without its results, nor an exception of its own: killed (the kernel's OOM killer, a
    user's kill) or exited from under its work. ``status`` is its wait status."""

    def __init__(self, status: int):
        how = (f"killed by signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status)
               else f"exit status {os.WEXITSTATUS(status)}")
        super().__init__(f"a forked process ended without its results ({how})")
        self.status, self.how = status, how


def _collected(pid: int, reading: int) -> list:
    """The results of the child ``pid`` (which it ends), or its exception raised; the pipe closed either way."""
    try:
        with os.fdopen(reading, "rb") as pipe:
            message = pipe.read()
    except BaseException:  # an interrupt while waiting for it
        _kill(pid, _GRACE_S)
        raise
    _, status = os.waitpid(pid, 0)
    if not message:
        raise ProcessDied(status)
    kind, value = pickle.loads(message)
    if kind == "error":
        raise value
    return value


_STOP = signal.SIGUSR1  # the parent's own signal to a child it no longer waits for (_kill)
_WRITING: list[str] = []  # the temporary files this process writes now (records.write_whole), for _stopped


@contextlib.contextmanager
def writing(path: str | os.PathLike) -> Iterator[None]:
    """Within the block this process writes the temporary file ``path``: a child stopped meanwhile removes it."""
    _WRITING.append(os.fspath(path))
    try:
        yield
    finally:
        _WRITING.remove(os.fspath(path))


def _stopped(signum, frame) -> None:
    """A child's _STOP: the temporary files it was writing removed, and its end at once. (A KeyboardInterrupt raised
    instead came, at times, out of a weakref callback or the garbage collector, which print it and go on: a
    traceback on the terminal, and a child that did not stop.)"""
    for path in list(_WRITING):
        with contextlib.suppress(OSError):
            os.unlink(path)
    os._exit(1)
_GRACE_S = 1.0  # how long such a child may take to remove the file it was writing


def _kill(pid: int, grace_s: float = 0.0) -> None:
    """End the child ``pid``: SIGKILL, or where it may be writing a file (an interruption of its work) first
    ``_STOP``, which it answers by removing that file and ending, and SIGKILL after ``grace_s`` (a child in a long
    C call, or one that does not end)."""
    try:
        if grace_s > 0:
            os.kill(pid, _STOP)
            deadline = time.monotonic() + grace_s
            while os.waitpid(pid, os.WNOHANG) == (0, 0):
                if time.monotonic() > deadline:
                    break
                time.sleep(0.005)
            else:
                return
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):  # it had ended and been reaped
        pass
