"""The solvers over the closed loop's tuple state, driven segment by segment, for a right-hand side that changes only
at known instants.

The closed loop's right-hand side changes when the history stack takes a point or a diverged run is frozen, and at no
other time. Between such changes nothing calls for a new solver start. :class:`PerRunSolver` (the default for the
adaptive methods) carries the project's stepper (aac_torch/stepper.py) across segments with each run's own step and
restarts only the runs whose right-hand side changed. :class:`ContinuedSolver` (``solver.per_run: false`` and
``solver.compile``) keeps one adaptive torchdiffeq solver for the whole batch (its step size, its last evaluation)
across the stack's recording times and restarts it, with the
step size it had, only where the right-hand side did change. Restarting at every recording costs an evaluation, an
initial-step search and a few short steps each time: more than half the evaluations of a paper run (benchmarks/).

A step may run past a recording time whose offer the stack then turns down; the right-hand side was the same on both
sides of it, so the step stands. Where the stack did change, the solver restarts from the dense-output state at that
time and the part of the step beyond it is discarded.

:class:`SegmentSolver` calls ``torchdiffeq.odeint`` afresh for every segment: the fixed-grid methods, and
``solver.continued: false`` for comparison.

With ``solver.compile: true`` each step of :class:`ContinuedSolver` (its stages, error ratio, step-size rule and
flags) is one graph compiled by :func:`compiled`; the eager and compiled steps run the same operations.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import torch
from torchdiffeq import odeint
from torchdiffeq._impl.interp import _interp_fit
from torchdiffeq._impl.misc import _check_inputs, _compute_error_ratio, _flat_to_shape
from torchdiffeq._impl.odeint import SOLVERS as TORCHDIFFEQ_SOLVERS

from aac_torch.stepper import ADAPTIVE_METHODS, AdaptiveStepper, SolverStalled

# torchdiffeq's private API used here (pinned in pyproject.toml): _check_inputs (tuple state -> flat tensor, the norm,
# the perturb wrapper), the solver classes with their tableaus and settings, _before_integrate (the initial step),
# _compute_error_ratio and _interp_fit; the step-size rule of _optimal_step_size is repeated in ContinuedSolver.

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
        stages = len(TORCHDIFFEQ_SOLVERS[method].tableau.alpha) + 1 if is_adaptive(method) else 4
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


def compiled(function: Callable) -> Callable:
    """``function`` compiled by TorchInductor into one C++ kernel sequence with a C++ wrapper, for fixed shapes.

    A step of a single paper run is some 30 tiny tensor operations per stage, each costing more in eager dispatch
    than in arithmetic; compiled, the whole step is one call (benchmarks/). The first call compiles (seconds; cached
    on disk for later processes) and a new shape compiles again.
    """
    return torch.compile(function, fullgraph=True, dynamic=False, options={"cpp_wrapper": True})


class ContinuedSolver:
    """One adaptive torchdiffeq method carried across segments; :meth:`restart` only where the right-hand side
    changed, keeping the step size.

    torchdiffeq's solver object supplies everything that defines the method: its Butcher tableau, the initial step
    search, the error norm (the max over the state's parts of their RMS), the step-size rule and the dense-output
    interpolant. The stepping loop is ours, for batches: torchdiffeq keeps the stages as the last axis of a (D, stages)
    tensor and sums along it, which on a batch of 256 IBVS runs (D = 352k) took more time than the right-hand side;
    here the stages are rows and every combination of them is one matrix-vector product, and the dense output at all
    the times a step covers is one product too.
    """

    UNSUPPORTED_OPTIONS = ("step_t", "jump_t", "perturb")

    def __init__(self, func: Callable, t0: float, y0: tuple[torch.Tensor, ...], method: str, rtol: float, atol: float,
                 options: dict[str, Any], compile: bool = False):
        if not is_adaptive(method):
            raise ValueError(f"{method} is not an adaptive Runge-Kutta method")
        unsupported = sorted(set(options) & set(self.UNSUPPORTED_OPTIONS))
        if unsupported:
            raise ValueError(f"solver options {unsupported} need solver.continued: false")
        y0 = tuple(y0)
        own_norm = "norm" in options
        grid = torch.tensor([t0, t0 + 1.0], dtype=y0[0].dtype, device=y0[0].device)
        self.shapes, flat_func, flat_y0, grid, rtol, atol, method, options, _, _ = _check_inputs(
            func, y0, grid, rtol, atol, method, dict(options), None, TORCHDIFFEQ_SOLVERS)
        solver = TORCHDIFFEQ_SOLVERS[method](func=flat_func, y0=flat_y0, rtol=rtol, atol=atol, **options)
        solver._before_integrate(grid)  # f(t0, y0) and the initial step search
        self.solver, self.func = solver, solver.func
        tableau = solver.tableau
        self._stages = list(zip(tableau.alpha.tolist(), tableau.beta))
        # first same as last (Dormand-Prince): the last stage is already the solution
        self._fsal = bool(tableau.c_sol[-1] == 0 and (tableau.c_sol[:-1] == tableau.beta[-1]).all())
        self._interpolant = self._interpolant_operator(tableau.c_sol, solver.mid)
        state = solver.rk_state
        self.t1 = state.t1  # the end of the last accepted step
        self.y1, self.f1, self.dt = state.y1, state.f1, state.dt
        self.rows: torch.Tensor | None = None  # (y0, its stages) (stages + 1, D), for the dense output on [t0, t1]
        self.span = (float(self.t1), float(self.t1))  # that step [t0, t1] in Python floats, for the dense output
        self._norm = solver.norm if own_norm else self._mixed_rms_norm
        self._attempt = compiled(self._attempt_eager) if compile else self._attempt_eager
        self._evaluate = compiled(self.func) if compile else self.func  # f at a restart
        # a compiled graph cannot count in a Python attribute: the evaluations of its stages are added to func.nfe
        self._counter = func if compile and hasattr(func, "nfe") else None

    @staticmethod
    def _interpolant_operator(c_sol: torch.Tensor, mid: torch.Tensor) -> torch.Tensor:
        """[u K] (5, 1 + stages): torchdiffeq's interpolant has the coefficients u y0 + h K k of the powers of
        x = (t - t0) / h, k the stage rows.

        ``_interp_fit`` is linear in y0, y1 = y0 + h c_sol k, y_mid = y0 + h mid k, f0 = k_0 and f1 = k_last, so
        applying it to y0 alone and to each stage alone (h = 1) gives the operator. The dense output at T times is
        then one (T, 1 + stages) x (1 + stages, D) product from the rows (y0, k), and a step that no requested time
        falls in costs nothing: on a batch's state, forming the coefficients took a tenth of each step."""
        unit, eye = torch.ones((), dtype=c_sol.dtype), torch.eye(len(c_sol), dtype=c_sol.dtype)
        on_y0 = torch.stack(_interp_fit(unit, unit, unit, 0 * unit, 0 * unit, unit))  # y0 = y1 = y_mid = 1, no slope
        on_k = torch.stack(_interp_fit(0 * c_sol, c_sol, mid.to(c_sol), eye[0], eye[-1], unit))  # one stage alone
        return torch.cat([on_y0[:, None], on_k], dim=1)

    def _mixed_rms_norm(self, flat: torch.Tensor) -> torch.Tensor:
        """torchdiffeq's default norm, the max over the state's parts of their RMS, over the parts that have entries
        (an empty part's RMS is NaN, which Python's max in torchdiffeq skips only because it does not come first)."""
        parts = [part for part in _flat_to_shape(flat, (), self.shapes) if part.numel()]
        return torch.stack([part.pow(2).mean().sqrt() for part in parts]).max()

    def _flat(self, y: tuple[torch.Tensor, ...]) -> torch.Tensor:
        return torch.cat([part.reshape(-1) for part in y])

    def restart(self, t: float, y: tuple[torch.Tensor, ...], runs: torch.Tensor | None = None) -> None:
        """Go on from state y at time t with a fresh evaluation of the right-hand side and the current step size
        (every run: the step is shared)."""
        flat = self._flat(y)
        self.t1 = torch.as_tensor(t, dtype=self.solver.dtype, device=flat.device)
        self.span = (float(t), float(t))
        self.y1, self.f1, self.rows = flat, self._evaluate(self.t1, flat), None
        if self._counter is not None:
            self._counter.nfe += 1

    CARRIED = ("t1", "y1", "f1", "dt", "rows")  # tensors; with ``span``, everything a step reads

    def snapshot(self) -> dict[str, Any]:
        """Copies of the last accepted step (its end, state, slope and rows) and the proposed step size."""
        return {"span": self.span, **{key: None if getattr(self, key) is None else getattr(self, key).clone()
                                      for key in self.CARRIED}}

    def restore(self, snapshot: dict[str, Any]) -> None:
        for key in self.CARRIED:
            setattr(self, key, None if snapshot[key] is None else snapshot[key].clone())
        self.span = tuple(snapshot["span"])

    def advance(self, times: Sequence[float]) -> States:
        """The states at increasing ``times`` after the current time, each part (T, ...) (dense output where a step
        passes them)."""
        pending, out, steps = list(times), [], 0
        while pending:
            covered = 0
            while covered < len(pending) and pending[covered] <= self.span[1]:
                covered += 1
            if covered:
                out.append(self._dense(pending[:covered]))
                pending = pending[covered:]
            if pending:
                if steps >= self.solver.max_num_steps:
                    raise SolverStalled(f"max_num_steps exceeded ({int(self.solver.max_num_steps)})")
                self._step()
                steps += 1
        flat = out[0] if len(out) == 1 else torch.cat(out)
        return tuple(_flat_to_shape(flat, (len(flat),), self.shapes))

    def _dense(self, times: list[float]) -> torch.Tensor:
        """(len(times), D) from the last step's interpolant."""
        if self.rows is None:  # just restarted: the only time covered is the current one
            return self.y1.expand(len(times), -1)
        t0, t1 = self.span
        powers = [[x ** k for k in range(5)] for x in ((t - t0) / (t1 - t0) for t in times)]  # a handful: in Python
        weights = torch.tensor(powers, dtype=self.y1.dtype, device=self.y1.device) @ self._interpolant
        weights[:, 1:] *= t1 - t0  # h
        return weights @ self.rows

    def _step(self) -> None:
        """One attempt, accepted or not, with torchdiffeq's tableau, error norm and step-size rule."""
        t0, y0 = self.t1, self.y1
        dt, y1, f1, rows, next_dt, flags = self._attempt(t0, self.dt, y0, self.f1)
        accepted, forward, finite, h = flags.tolist()  # the one synchronisation of a step
        if not forward:
            raise SolverStalled(f"underflow in dt {h}")
        if not finite:
            raise SolverStalled("non-finite values in the state")
        if self._counter is not None:
            self._counter.nfe += len(self._stages)
        if accepted:
            self.rows = rows
            self.t1, self.y1, self.f1 = t0 + dt, y1, f1
            self.span = (self.span[1], self.span[1] + h)  # float(t0 + dt), as the tensor sum rounds alike
        self.dt = next_dt

    def _attempt_eager(self, t0: torch.Tensor, dt: torch.Tensor, y0: torch.Tensor,
                       f0: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """One step attempt from (t0, y0) with f0 = f(t0, y0) and the proposed step dt: (the step taken, y1,
        f(t1, y1), the rows (y0, stages) (stages + 1, D) of the interpolant, the next proposed step, and the flags
        (accepted, t0 + dt > t0, y0 finite, the step taken) as numbers).

        Tensors only, with no Python branch on their values, so that ``solver.compile`` can make it one graph; the
        step-size rule is torchdiffeq's ``_optimal_step_size`` written with ``where`` for that reason.
        """
        s = self.solver
        dt = torch.where(torch.isfinite(dt), dt, s.min_step).clamp(s.min_step, s.max_step)
        t1 = t0 + dt
        h = dt.to(y0.dtype)
        rows = y0.new_empty(len(self._stages) + 2, y0.numel())  # y0, then one row per stage
        rows[0] = y0
        k = rows[1:]
        k[0] = f0
        for i, (alpha, beta) in enumerate(self._stages):
            yi = y0 + (beta * h) @ k[:i + 1]
            k[i + 1] = self.func(t1 if alpha == 1.0 else t0 + alpha * dt, yi)
        y1 = yi if self._fsal else y0 + (s.tableau.c_sol * h) @ k
        error = (s.tableau.c_error * h) @ k
        ratio = _compute_error_ratio(error, s.rtol, s.atol, y0, y1, self._norm).to(dt.dtype)
        accepted = ((ratio <= 1) & (dt <= s.max_step)) | (dt <= s.min_step)
        shrink = torch.where(ratio < 1, torch.ones_like(s.dfactor), s.dfactor)
        factor = torch.where(ratio == 0, s.ifactor, torch.min(s.ifactor, torch.max(
            s.safety / ratio ** (1.0 / s.order), shrink)))
        next_dt = (dt * factor).clamp(s.min_step, s.max_step)
        flags = torch.stack([accepted, t1 > t0, torch.isfinite(y0).all()]).to(dt.dtype)
        return dt, y1, k[-1], rows, next_dt, torch.cat([flags, dt[None]])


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
        starts = torch.tensor([0, *self.sizes]).cumsum(0).tolist()
        self._columns = torch.cat([torch.arange(starts[i], starts[i + 1]) for i, keep in enumerate(self.light)
                                   if keep]).to(y0[0].device)
        self.active = active
        self.stepper = AdaptiveStepper(lambda t, y, runs: self._flat(func(t, self._parts(y), runs)), t0,
                                       self._flat(y0), self.sizes, method, rtol, atol, **options)

    def _flat(self, parts: Sequence[torch.Tensor]) -> torch.Tensor:
        return torch.cat([part.reshape(part.shape[0], -1) for part in parts], dim=1)

    def _parts(self, flat: torch.Tensor, light: bool = False) -> tuple[torch.Tensor | None, ...]:
        """The parts of flat states (..., D) (``light``: of their light columns, None for the others)."""
        lead = flat.shape[:-1]
        if not light:
            return tuple(part.reshape(*lead, *shape)
                         for part, shape in zip(flat.split(self.sizes, dim=-1), self.shapes))
        kept = [size for size, keep in zip(self.sizes, self.light) if keep]
        parts = iter(flat.split(kept, dim=-1))
        return tuple(next(parts).reshape(*lead, *shape) if keep else None
                     for shape, keep in zip(self.shapes, self.light))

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

    def advance(self, times: Sequence[float]) -> States:
        """The states at increasing ``times``, each part (T, B, ...); a frozen run holds its state."""
        return self._parts(self.stepper.advance(times, self.active))

    def advance_through(self, times: Sequence[float], ends: Sequence[int],
                        runs: torch.Tensor | None = None) -> tuple[States, States, torch.Tensor]:
        """Through several segments: (the light parts at every time (T, B, ...), the others None; every part at
        the positions ``ends`` of the segments' ends (E, B, ...); each run's proposed step and counts there
        (E, B, 3), for :meth:`restart`). Only the active runs of ``runs`` (a (B,) mask; None: all) step; the others'
        entries are their current states."""
        active = self.active if runs is None else self.active & runs
        light, ends_out = self.stepper.advance_through(times, active, self._columns, ends)
        return self._parts(light, light=True), self._parts(ends_out), self.stepper.last_outputs.kept_steps

    def snapshot(self) -> dict[str, torch.Tensor]:
        """The stepper's state (:meth:`AdaptiveStepper.snapshot`)."""
        return self.stepper.snapshot()

    def restore(self, snapshot: dict[str, torch.Tensor]) -> None:
        self.stepper.restore(snapshot)
