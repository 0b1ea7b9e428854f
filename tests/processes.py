"""Helpers of the tests that start ``aac-run`` as a child process and signal it."""

from __future__ import annotations

import re
import signal
import subprocess
import threading
import time


def default_sigint():
    """In the child: Ctrl-C as a terminal delivers it, even where the test runs in the background of a shell
    (whose children inherit SIGINT ignored, so that the signal would never arrive)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class ChildStderr:
    """A child's stderr read as it comes, on a thread (tqdm writes its bar with carriage returns, not lines)."""

    def __init__(self, process):
        self.text = ""
        self.thread = threading.Thread(target=self._read, args=(process.stderr,), daemon=True)
        self.thread.start()

    def _read(self, stream):
        for chunk in iter(lambda: stream.read(1), ""):
            self.text += chunk

    def simulated(self) -> float:
        """The simulated seconds the progress bar last showed (0 before the integration)."""
        shown = re.findall(r"(\d+\.\d\d)/\d+\.\d\d s", self.text)
        return float(shown[-1]) if shown else 0.0

    def wait_for(self, marker: str, timeout: float = 120) -> None:
        """Until ``marker`` shows on the child's stderr (an assertion error after ``timeout`` seconds)."""
        deadline = time.monotonic() + timeout
        while marker not in self.text and time.monotonic() < deadline:
            time.sleep(0.01)
        assert marker in self.text, self.text


def interrupted_on(process, marker: str, signum: int, timeout: float = 60) -> ChildStderr:
    """Send ``signum`` to the child ``process`` once ``marker`` shows on its stderr, and wait for its end: its
    stderr, read to the end."""
    stderr = ChildStderr(process)
    stderr.wait_for(marker)
    process.send_signal(signum)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:  # killed, not left running: a child left behind fails the later tests' checks
        process.kill()
        process.wait()
        stderr.thread.join(timeout=10)
        raise AssertionError(f"the child did not end within {timeout} s of signal {signum}; its stderr:\n"
                             f"{stderr.text}") from None
    stderr.thread.join(timeout=10)
    return stderr
