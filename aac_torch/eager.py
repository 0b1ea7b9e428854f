"""Whether the code runs eagerly or is being traced into a compiled graph (``solver.compile``).

Two shortcuts of the laws pay in eager mode and cannot be traced (they branch on a tensor's value or turn it into a
Python float), so they are taken only where :func:`eager` says so; nothing else in the plants, laws, probes or limits
knows of compilation. Measured side by side (5 runs each, medians, 2 cores), without the two shortcuts the IBVS
paper run took 7 % longer with per-run steps (1.64 s against 1.53 s) and 12 % with the shared step (1.46 s against
1.30 s): the paper probe evaluated in Python floats at the solver's 0-d time, and the ball projection returned at
once where every run is well inside its ball.
"""

from __future__ import annotations

import torch


def eager() -> bool:
    """True unless torch.compile is tracing the caller."""
    return not torch.compiler.is_compiling()
