"""The solvers over the closed loop's tuple state, driven segment by segment, for a right-hand side that changes only
at known instants.

The closed loop's right-hand side changes when the history stack takes a point or a diverged run is frozen, and at no
other time. Between such changes nothing calls for a new solver start, so the adaptive methods' solvers are carried
across the segments (restarting at every recording cost more than half the evaluations of a paper run: 2746 against
1390), both on the project's stepper (aac_torch/stepper.py):

* :class:`PerRunSolver` (the default): each run of a batch its own time and step; only the runs whose right-hand
  side changed restart.
* :class:`SharedStepSolver` (``solver.per_run: false``, and ``solver.compile``): one step for the whole batch, as
  torchdiffeq takes it; every run restarts, with the step size it had.

A step may run past a recording time whose offer the stack then turns down; the right-hand side was the same on both
sides of it, so the step stands. Where the stack did change, the solver restarts from the dense-output state at that
time and the part of the step beyond it is discarded.

:class:`SegmentSolver` calls ``torchdiffeq.odeint`` afresh for every segment: the fixed-grid methods, and
``solver.continued: false`` for comparison. Nothing here reads torchdiffeq's private API; the stepper takes the
methods' constants from it.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import torch
from aac_torch.torchdiffeq_lazy import odeint  # torchdiffeq's, without its SciPy import

from aac_torch.stepper import ADAPTIVE_METHODS, AdaptiveStepper, SolverStalled, tableau

States = tuple[torch.Tensor, ...]  # every part of the state at T times, stacked along a leading time axis


def is_adaptive(method: str) -> bool:
    return method in ADAPTIVE_METHODS


class SegmentSolver:
    """``odeint`` from the last state reached to the times asked for: one solver start per :meth:`advance`.

    A stall is :class:`SolverStalled` here too, also under ``python -O`` (which strips torchdiffeq's assertions):
    with ``max_num_steps`` in the options, an advance that evaluates the right-hand side more often than that many
    steps of the method could stops."""

    def __init__(self, func: Callable, t0: float, y0: tuple[torch.Tensor, ...], method: str, rtol: float, atol: float,
                 options: dict[str, Any]):
        self.func, self.method, self.rtol, self.atol, self.options = func, method, rtol, atol, options
        steps = options.get("max_num_steps")
        stages = tableau(method).stages if is_adaptive(method) else 4
        self.max_evaluations = None if steps is None else (int(steps) + 2) * stages
        self.restart(t0, y0)

    def restart(self, t: float, y: tuple[torch.Tensor, ...], runs: torch.Tensor | None = None) -> None:
        """Go on from state y at time t (the right-hand side may have changed; every run restarts)."""
        self.t, self.y = t, tuple(y)

    def snapshot(self) -> dict[str, Any]:
        """The time and state it goes on from (each advance starts the solver afresh)."""
        return {"t": self.t, "y": tuple(part.clone() for part in self.y)}

    def restore(self, snapshot: dict[str, Any]) -> None:
        self.restart(float(snapshot["t"]), snapshot["y"])

    def advance(self, times: Sequence[float]) -> States:
        """The states at increasing ``times`` after the current time, each part (T, ...); the last becomes the
        current state."""
        grid = torch.as_tensor([self.t, *times], dtype=torch.float64, device=self.y[0].device)
        evaluations = 0

        def counted(t, y):
            nonlocal evaluations
            evaluations += 1
            if self.max_evaluations is not None and evaluations > self.max_evaluations:
                raise SolverStalled(f"max_num_steps exceeded ({self.options['max_num_steps']})")
            return self.func(t, y)

        try:
            solution = odeint(counted, self.y, grid.to(self.y[0].dtype), method=self.method, rtol=self.rtol,
                              atol=self.atol, options=dict(self.options))
        except AssertionError as error:  # torchdiffeq's own checks, where assertions run
            if not any(text in str(error) for text in ("underflow in dt", "max_num_steps")):
                raise
            raise SolverStalled(str(error)) from None
        states = tuple(part[1:] for part in solution)
        self.restart(float(times[-1]), tuple(part[-1] for part in states))
        return states


class SharedStepSolver:
    """One adaptive step for the whole batch, carried across segments; :meth:`restart` only where the right-hand side
    changed, keeping the step size: torchdiffeq's own semantics for a batch (one error norm over the batch's state).

    It is the project's :class:`~aac_torch.stepper.AdaptiveStepper` with the batch as one run whose state is every
    part flattened, part after part (torchdiffeq's layout, so that the stepper's mixed RMS norm over the parts is
    torchdiffeq's over the tuple). With ``compile`` each step attempt is one compiled graph; ``func`` then counts
    only its eager evaluations, and the compiled ones are added to ``func.nfe`` (where it has one) after each call.
    """

    def __init__(self, func: Callable, t0: float, y0: tuple[torch.Tensor, ...], method: str, rtol: float, atol: float,
                 options: dict[str, Any], compile: bool = False):
        unsupported = sorted(set(options) - set(PerRunSolver.OPTIONS))
        if unsupported:
            raise ValueError(f"solver options {unsupported} need solver.continued: false")
        self.func = func
        self.shapes = [part.shape for part in y0]
        self.sizes = [part.numel() for part in y0]
        self._counter = func if hasattr(func, "nfe") else None
        self.stepper = AdaptiveStepper(self._rates, t0, self._flat(y0)[None], self.sizes, method, rtol, atol,
                                       compile=compile, **options)
        self._counted = 0  # compiled evaluations already added to func.nfe
        self._every = torch.zeros(1, dtype=torch.long, device=y0[0].device)  # the stepper's one run

    def _flat(self, parts: Sequence[torch.Tensor]) -> torch.Tensor:
        return torch.cat([part.reshape(-1) for part in parts])

    def _parts(self, flat: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(..., D) -> parts (..., *shape)."""
        lead = flat.shape[:-1]
        return tuple(part.reshape(*lead, *shape) for part, shape in zip(flat.split(self.sizes, dim=-1), self.shapes))

    def _rates(self, t: torch.Tensor, y: torch.Tensor, runs: torch.Tensor) -> torch.Tensor:
        return self._flat(self.func(t[0], self._parts(y[0])))[None]

    def _count(self) -> None:
        if self._counter is not None:
            self._counter.nfe += self.stepper.compiled_evaluations - self._counted
        self._counted = self.stepper.compiled_evaluations

    def restart(self, t: float, y: tuple[torch.Tensor, ...], runs: torch.Tensor | None = None) -> None:
        """Go on from state y at time t with a fresh evaluation of the right-hand side and the current step size
        (every run: the step is shared)."""
        self.stepper.restart(t, self._flat(y)[None])

    def advance(self, times: Sequence[float]) -> States:
        """The states at increasing ``times`` after the current time, each part (T, ...).

        The loop of :meth:`AdaptiveStepper.advance` for its one run, in Python floats: a compiled step is a fraction
        of a millisecond, and the per-run loop's tensor bookkeeping doubled a compiled paper run's time."""
        stepper, pending, out, attempts = self.stepper, list(times), [], 0
        t0, t1 = float(stepper.t0[0]), float(stepper.t1[0])  # the last accepted step (t0 == t1: none yet)
        if pending:
            stepper.span(t1, pending[-1])
        try:
            while pending:
                covered = 0
                while covered < len(pending) and pending[covered] <= t1:
                    covered += 1
                if covered:
                    out.append(stepper.dense_alone(t0, t1, pending[:covered]))
                    pending = pending[covered:]
                if pending:
                    if attempts >= stepper.max_num_steps:
                        raise SolverStalled.too_many_steps(stepper.max_num_steps)
                    if len(stepper.step(self._every)):
                        t0, t1 = t1, float(stepper.t1[0])
                    attempts += 1
        except SolverStalled as stall:  # the stepper's one run is the whole batch: not known per run
            raise SolverStalled(str(stall)) from None
        finally:
            self._count()
        return self._parts(out[0] if len(out) == 1 else torch.cat(out))

    def snapshot(self) -> dict[str, torch.Tensor]:
        return self.stepper.snapshot()

    def restore(self, snapshot: dict[str, torch.Tensor]) -> None:
        self.stepper.restore(snapshot)


class PerRunSolver:
    """The project's :class:`~aac_torch.stepper.AdaptiveStepper` over a tuple state: every run has its own time and
    step, carried across segments; :meth:`restart` restarts only the runs it is given.

    ``func(t, state, runs)`` evaluates the rows of the runs ``runs`` (R,): times (R,) and the parts of their
    states, (R, ...) each. ``active`` (B,) is the run's mask of runs still integrated (changed in place by the caller):
    a frozen run is never evaluated. ``light`` (one flag per part) names the parts :meth:`advance_through` returns at
    every time; the others (a batch's Gamma, most of its state) only at the segments' ends."""

    OPTIONS = ("max_num_steps", "first_step", "min_step", "max_step", "safety", "ifactor", "dfactor")

    def __init__(self, func: Callable, t0: float, y0: tuple[torch.Tensor, ...], method: str, rtol: float, atol: float,
                 options: dict[str, Any], active: torch.Tensor, light: Sequence[bool] | None = None):
        unsupported = sorted(set(options) - set(self.OPTIONS))
        if unsupported:
            raise ValueError(f"solver options {unsupported} need solver.continued: false")
        self.shapes = [part.shape[1:] for part in y0]
        self.sizes = [int(torch.Size(shape).numel()) for shape in self.shapes]
        self.light = [True] * len(y0) if light is None else list(light)
        # the flat state holds the light parts first: their columns are then one leading block, which the stepper
        # reads as a view of its rows (an index_select of the light columns was a fifth of a batch's dense output)
        self._order = sorted(range(len(y0)), key=lambda i: not self.light[i])
        self._flat_sizes = [self.sizes[i] for i in self._order]
        self._light_count = sum(self.light)
        width = sum(self._flat_sizes[:self._light_count])
        self._columns = torch.arange(width, device=y0[0].device)
        # the parts that are not rows already: Gamma (N, N) and J (), viewed and flattened once per evaluation each
        self._shaped = {i: tuple(shape) for i, shape in enumerate(self.shapes) if len(shape) != 1}
        self.active = active
        self.stepper = AdaptiveStepper(lambda t, y, runs, out=None: self._flat(func(t, self._parts(y), runs), out),
                                       t0, self._flat(y0), self._flat_sizes, method, rtol, atol, writes_out=True,
                                       **options)

    def _flat(self, parts: Sequence[torch.Tensor], out: torch.Tensor | None = None) -> torch.Tensor:
        # rows already flat (x, Wc, Wa, theta_hat) go in as they are: a reshape is an op per part and evaluation
        flat = [parts[i].reshape(parts[i].shape[0], -1) if i in self._shaped else parts[i] for i in self._order]
        return torch.cat(flat, dim=1, out=out)

    def _parts(self, flat: torch.Tensor, light: bool = False) -> tuple[torch.Tensor | None, ...]:
        """The parts of flat states (..., D) (``light``: of their light columns (the leading ones), None for the
        others)."""
        lead = flat.shape[:-1]
        # split_with_sizes: Tensor.split's Python wrapper cost a third of the split, once per evaluation
        pieces = flat.split_with_sizes(self._flat_sizes[:self._light_count] if light else self._flat_sizes, dim=-1)
        parts: list[torch.Tensor | None] = [None] * len(self.shapes)
        for i, piece in zip(self._order, pieces):
            shape = self._shaped.get(i)
            parts[i] = piece if shape is None else piece.view(*lead, *shape)  # a split of the last axis: a view
        return tuple(parts)

    @property
    def accepted(self) -> torch.Tensor:
        """Accepted steps per run, (B,)."""
        return self.stepper.accepted

    def restart(self, t: float, y: tuple[torch.Tensor, ...], runs: torch.Tensor | None = None,
                steps: torch.Tensor | None = None) -> None:
        """Runs ``runs`` (a (B,) mask, or None: every active run) go on from their states in ``y`` (B, ...) at t;
        ``steps`` (B, 3), what :meth:`advance_through` gave at that time, takes back the steps they took beyond it."""
        mask = self.active if runs is None else runs & self.active
        index = mask.nonzero().flatten()
        if steps is not None:
            self.stepper.rewind(index, steps[index])
        self.stepper.restart(t, self._flat(y)[index], index)

    def hold(self, runs: torch.Tensor, y: tuple[torch.Tensor, ...]) -> None:
        """Runs ``runs`` (a (B,) mask, frozen by the caller) hold their states in ``y`` from now on."""
        index = runs.nonzero().flatten()
        self.stepper.y1[index] = self._flat(y)[index]

    def advance_through(self, times: Sequence[float], ends: Sequence[int], runs: torch.Tensor | None = None,
                        at_end: Callable | None = None,
                        start: tuple[torch.Tensor, ...] | None = None) -> tuple[States, States, torch.Tensor]:
        """Through several segments: (the light parts at every time (T, B, ...), the others None; every part at
        the positions ``ends`` of the segments' ends (E, B, ...); each run's proposed step and counts there
        (E, B, 3), for :meth:`restart`). Only the active runs of ``runs`` (a (B,) mask; None: all) step; the others'
        entries are their current states.

        ``at_end(runs, j, light, ends)`` settles runs at their own segment ends as they reach them (the stepper's
        ``at_end``, with the light parts at every time so far, (T, B, ...) each, and every part at the ends so far,
        (E, B, ...) each): it returns (restart, freeze) masks
        of ``runs``; ``start`` is the state at the first time, which a run frozen in the first segment holds."""
        active = self.active if runs is None else self.active & runs
        hook = None
        if at_end is not None:
            def hook(rows: torch.Tensor, j: torch.Tensor, out: torch.Tensor,
                     kept: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
                return at_end(rows, j, self._parts(out, light=True), self._parts(kept))
        light, ends_out, steps = self.stepper.advance_through(times, active, self._columns, ends, hook,
                                                              None if start is None else self._flat(start))
        return self._parts(light, light=True), self._parts(ends_out), steps

    def snapshot(self) -> dict[str, torch.Tensor]:
        """The stepper's state (:meth:`AdaptiveStepper.snapshot`)."""
        return self.stepper.snapshot()

    def restore(self, snapshot: dict[str, torch.Tensor]) -> None:
        self.stepper.restore(snapshot)
