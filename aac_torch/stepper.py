"""An embedded Runge-Kutta integrator for batches whose runs each keep their own time and step size.

The method's data (Butcher tableau, dense-output weights, order) is torchdiffeq's, read as constants; everything
else is ours and follows torchdiffeq's adaptive solvers step for step, so that a single run takes the same steps:
the initial step of Hairer, Norsett & Wanner (Solving ODEs I, II.4), the error ratio against
``atol + rtol max(|y0|, |y1|)`` in the mixed RMS norm (the largest RMS over the state's parts), the step-size rule
``dt min(ifactor, max(safety / ratio^(1/order), dfactor))`` and the fourth-order dense output through y0, y1, the
midpoint and both slopes.

Unlike torchdiffeq, each of the B runs has its own norm, time, step and accept/reject decision (as torchode does
per sample), and a step evaluates the right-hand side only on the runs that still have times to reach: a run that
turns stiff costs its own steps and no one else's, and a finished or frozen run costs nothing. The right-hand side
is called as ``func(t, y, runs)`` with the rows of those runs only: times (R,), states (R, D) and their run indices
(R,), so that per-run parameters can follow the rows.
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from aac_torch.torchdiffeq_lazy import SOLVERS as _TORCHDIFFEQ_SOLVERS  # the methods' constants only

from aac_torch.checkpoint import copies, load_copies

RowFunction = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
Columns = slice | torch.Tensor | None  # some columns of the state (None: all)


def _as_index(columns: torch.Tensor | None) -> Columns:
    """``columns`` as a slice where they are one increasing block: the rows' columns are then views, where an
    index tensor copies them (an index_select of a 1024-run batch's light columns took 0.2-0.6 ms a dense output)."""
    if columns is None or not len(columns):
        return columns
    first, count = int(columns[0]), len(columns)
    if torch.equal(columns.cpu(), torch.arange(first, first + count)):
        return slice(first, first + count)
    return columns


def _columns_of(values: torch.Tensor, runs: torch.Tensor, columns: Columns, axis: int = 0) -> torch.Tensor:
    """``values``' entries of ``runs`` along ``axis`` (the runs' axis), only ``columns`` of the last: one gather, of
    those columns alone."""
    lead = (slice(None),) * axis
    if columns is None or isinstance(columns, slice):
        return values[(*lead, runs) if columns is None else (*lead, runs, columns)]
    return values[(*lead, runs[:, None], columns[None])]


def compiled(function: Callable) -> Callable:
    """``function`` compiled by TorchInductor into one C++ kernel sequence with a C++ wrapper, for fixed shapes.

    A step of a single paper run is some 30 tiny tensor operations per stage, each costing more in eager dispatch
    than in arithmetic; compiled, the whole step is one call (benchmarks/). The first call compiles (seconds; cached
    on disk for later processes) and a new shape compiles again.
    """
    return torch.compile(function, fullgraph=True, dynamic=False, options={"cpp_wrapper": True})

ADAPTIVE_METHODS = ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun")
# a step whose error ratio is NaN: an error estimate that overflowed, or a right-hand side that gave NaN or inf (a
# plant's Y(x), a probe); it said "its error overflowed" alone, for a NaN in a user's regressor too
NON_FINITE = "a non-finite step (the right-hand side or its error estimate not finite)"


class SolverStalled(RuntimeError):
    """The solver could not go on: a step size that underflows, or more step attempts than ``max_num_steps`` in
    one segment. ``runs`` are the batch's runs it stalled on (None: not known per run)."""

    def __init__(self, message: str, runs: list[int] | None = None):
        super().__init__(message)
        self.runs = runs

    @classmethod
    def too_many_steps(cls, limit: int, runs: list[int] | None = None) -> SolverStalled:
        """More step attempts than ``limit`` in one segment: said so, for a smooth run whose method needs more
        (adaptive_heun at rtol 1e-7) as for a blow-up. torchdiffeq's own limit counts per output time instead."""
        return cls(f"max_num_steps exceeded: {limit} step attempts in one stack segment; a method of low order may "
                   "need more (solver.options.max_num_steps)", runs)


@dataclass(frozen=True)
class Tableau:
    """An embedded explicit Runge-Kutta method: stage times ``alpha``, stage weights ``beta`` (one row per stage),
    solution weights ``c_sol``, error weights ``c_error``, the weights ``c_mid`` of the midpoint for the dense
    output, and the ``order`` of its step-size rule."""

    alpha: tuple[float, ...]
    beta: tuple[tuple[float, ...], ...]
    c_sol: tuple[float, ...]
    c_error: tuple[float, ...]
    c_mid: tuple[float, ...]
    order: int

    @property
    def stages(self) -> int:
        return len(self.alpha) + 1

    @property
    def fsal(self) -> bool:
        """First same as last: the last stage is the solution and its slope the next step's first."""
        return self.c_sol[-1] == 0 and tuple(self.c_sol[:-1]) == tuple(self.beta[-1])


def tableau(method: str) -> Tableau:
    """The constants of a torchdiffeq adaptive method, e.g. ``tableau("dopri5")``."""
    if method not in ADAPTIVE_METHODS:
        raise ValueError(f"method: expected one of {list(ADAPTIVE_METHODS)}, got {method!r}")
    solver = _TORCHDIFFEQ_SOLVERS[method]
    data = solver.tableau
    return Tableau(alpha=tuple(data.alpha.tolist()), beta=tuple(tuple(row.tolist()) for row in data.beta),
                   c_sol=tuple(data.c_sol.tolist()), c_error=tuple(data.c_error.tolist()),
                   c_mid=tuple(solver.mid.tolist()), order=solver.order)


def powers_of(x: float) -> list[float]:
    """1, x, ..., x^4 for the dense output, each the one before times x: torchdiffeq's interpolation takes them so,
    and the batch's dense output (a cumulative product) gives the same bits. A pow per power took a 1024-run batch
    0.3-0.5 ms a dense output, ten times the products."""
    powers = [1.0]
    for _ in range(4):
        powers.append(powers[-1] * x)
    return powers


def interpolant(method: Tableau, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The dense output as an operator (5, 1 + stages): row k holds the coefficient of x^k, x = (t - t0) / h, as a
    combination of y0 (column 0) and of h times each stage (the others).

    It is torchdiffeq's quartic through y0, y1, y_mid and the slopes f0 = k_0, f1 = k_last, with y1 = y0 + h c_sol k
    and y_mid = y0 + h c_mid k written out; the dense output at T times is then (T, 1 + stages) @ (1 + stages, D)."""
    c_sol = torch.tensor(method.c_sol, dtype=torch.float64)
    c_mid = torch.tensor(method.c_mid, dtype=torch.float64)
    f0, f1 = torch.eye(method.stages, dtype=torch.float64)[[0, -1]]
    # coefficients of (y0 | h k) in e, d, c, b, a of y(x) = e + d x + c x^2 + b x^3 + a x^4 (torchdiffeq's _interp_fit)
    on_y0 = torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0], dtype=torch.float64)  # y0 = y1 = y_mid: only e survives
    on_k = torch.stack([0 * c_sol, f0, (f1 - 4 * f0) - 5 * c_sol + 16 * c_mid,
                        (5 * f0 - 3 * f1) + 14 * c_sol - 32 * c_mid, 2 * (f1 - f0) - 8 * c_sol + 16 * c_mid])
    return torch.cat([on_y0[:, None], on_k], dim=1).to(dtype=dtype, device=device)


class AdaptiveStepper:
    """Integrates ``func`` for B runs, each with its own time and step, through requested times.

    Parameters
    ----------
    func : callable
        ``func(t, y, runs) -> dy/dt`` on rows: t (R,), y (R, D), runs (R,) the run of each row.
    t0 : float
        The common start time.
    y0 : torch.Tensor
        The initial states, (B, D).
    parts : sequence of int
        The sizes of the state's parts along D, for the mixed RMS norm (torchdiffeq's default norm).
    method : str
        An adaptive method of torchdiffeq (:data:`ADAPTIVE_METHODS`).
    rtol, atol : float
        Tolerances.
    max_num_steps : int
        The most step attempts a run may take in one call of :meth:`advance` (in one segment of
        :meth:`advance_through`) before :class:`SolverStalled`.
    first_step, min_step, max_step, safety, ifactor, dfactor
        torchdiffeq's options of the same names and defaults.
    compile : bool
        Whether each step attempt of all the runs (its stages, error ratio) is one compiled graph (:func:`compiled`);
        a compiled attempt's evaluations are counted in ``compiled_evaluations``, not by ``func``.
    writes_out : bool
        Whether ``func`` takes ``out=``, a (R, D) row block it writes dy/dt into: the stages are then written
        straight into the step's stage rows, without a copy per evaluation.
    """

    CARRIED = ("t0", "t1", "y1", "f1", "dt", "rows", "accepted", "rejected")  # the stepper's state

    def __init__(self, func: RowFunction, t0: float, y0: torch.Tensor, parts: Sequence[int], method: str = "dopri5",
                 rtol: float = 1e-7, atol: float = 1e-9, max_num_steps: int = 2 ** 31 - 1,
                 first_step: float | None = None, min_step: float = 0.0, max_step: float = math.inf,
                 safety: float = 0.9, ifactor: float = 10.0, dfactor: float = 0.2, compile: bool = False,
                 writes_out: bool = False):
        self.func, self.method, self.writes_out = func, tableau(method), writes_out
        self.rtol, self.atol, self.max_num_steps = float(rtol), float(atol), int(max_num_steps)
        self.min_step, self.max_step = float(min_step), float(max_step)
        self.safety, self.ifactor, self.dfactor = float(safety), float(ifactor), float(dfactor)
        dtype, device = y0.dtype, y0.device
        time = torch.promote_types(torch.float64, dtype)  # times in float64 whatever the state's dtype, as torchdiffeq
        # the tableau's rows as (1, s) matrices: a combination of stages is one matrix product (:meth:`_combination`)
        self._beta = [torch.tensor([row], dtype=dtype, device=device) for row in self.method.beta]
        self._c_sol = torch.tensor([self.method.c_sol], dtype=dtype, device=device)
        self._c_error = torch.tensor([self.method.c_error], dtype=dtype, device=device)
        self._interpolant = interpolant(self.method, dtype, device)
        # the non-empty parts' sizes, one row per run, for the norm's one segment_reduce
        self._part_sizes = torch.tensor([size for size in parts if size > 0], device=device)[None]
        self.batch, self.size = y0.shape
        every = torch.arange(self.batch, device=device)
        self.t1 = torch.full((self.batch,), float(t0), dtype=time, device=device)  # each run's time
        self.y1 = y0.clone()
        self.f1 = self._evaluate(self.t1, self.y1, every)
        self.t0 = self.t1.clone()  # the start of each run's last accepted step (t0 == t1: no step yet)
        # (y0, stages) of that step, stage-major
        self.rows = y0.new_zeros(self.method.stages + 1, self.batch, self.size)
        self.accepted = torch.zeros(self.batch, dtype=torch.long, device=device)
        self.rejected = torch.zeros(self.batch, dtype=torch.long, device=device)
        self.dt = (torch.full_like(self.t1, float(first_step)) if first_step is not None
                   else self._initial_step(self.t1, self.y1, self.f1, every))
        # the smallest step that still moves a time of the current call's magnitude (set by advance_through): a run
        # whose rates are so large that its steps fall below it (a gain of 1e300) stalls, instead of stepping forever
        self._floor = torch.zeros((), dtype=time, device=device)
        self.compiled_evaluations = 0
        self._compiled_attempt = compiled(self._attempt_every) if compile else None

    # --- the method's pieces, on rows ---------------------------------------------------------------------------
    def _evaluate(self, t: torch.Tensor, y: torch.Tensor, runs: torch.Tensor) -> torch.Tensor:
        return self.func(t.to(y.dtype), y, runs)

    def norm(self, values: torch.Tensor) -> torch.Tensor:
        """The mixed RMS norm of each row (R, D) -> (R,): the largest RMS over the state's non-empty parts.

        One segment_reduce for every part's mean: a slice and a mean per part cost a run alone 35 us a step, and a
        256-run IBVS batch 5 ms (the slices of a row-major batch are strided)."""
        means = torch.segment_reduce(values * values, "mean", lengths=self._part_sizes.expand(len(values), -1),
                                     axis=1)
        return means.amax(dim=1).sqrt()

    def _initial_step(self, t0: torch.Tensor, y0: torch.Tensor, f0: torch.Tensor, runs: torch.Tensor) -> torch.Tensor:
        """Hairer's initial step per run, as torchdiffeq's _select_initial_step (order = the method's - 1)."""
        scale = self.atol + y0.abs() * self.rtol
        d0, d1 = self.norm(y0 / scale), self.norm(f0 / scale)
        h0 = torch.where((d0 < 1e-5) | (d1 < 1e-5), torch.full_like(d0, 1e-6), 0.01 * d0 / d1).abs()
        f1 = self._evaluate(t0 + h0, y0 + h0[:, None] * f0, runs)
        d2 = (self.norm((f1 - f0) / scale) / h0).abs()
        small = (d1 <= 1e-15) & (d2 <= 1e-15)
        h1 = torch.where(small, torch.clamp(h0 * 1e-3, min=1e-6),
                         (0.01 / torch.maximum(d1, d2)) ** (1.0 / self.method.order)).abs()
        return torch.minimum(100 * h0, h1).to(t0.dtype)

    def _take(self, rows: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
        """(t1, y1, f1, dt) of the runs ``rows`` (None: all, without a copy)."""
        if rows is None:
            return self.t1, self.y1, self.f1, self.dt
        return self.t1[rows], self.y1[rows], self.f1[rows], self.dt[rows]

    def _attempt(self, rows: torch.Tensor, every: bool) -> tuple[torch.Tensor, ...]:
        """One step attempt of the runs ``rows`` (``every``: they are all the runs): (t0, dt, t1, y1, f1, the
        interpolant rows (1 + stages, R, D), the error ratio (R,))."""
        t0, y0, f0, dt = self._take(None if every else rows)
        dt = dt.clamp(self.min_step, self.max_step)
        t1 = t0 + dt
        y1, k, ratio = self._stages(y0, f0, dt[:, None].to(y0.dtype),
                                    [t1 if alpha == 1.0 else t0 + alpha * dt for alpha in self.method.alpha], rows)
        return t0, dt, t1, y1, k[-1], k, ratio.to(dt.dtype)

    def _stages(self, y0: torch.Tensor, f0: torch.Tensor, h: torch.Tensor | float,
                stage_times: Sequence[torch.Tensor], rows: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The stages of a step h ((R, 1), or a float for a run alone) from y0 (R, D) with slope f0, the rows at
        ``stage_times`` ((R,) each, one per stage): (y1, the interpolant rows (1 + stages, R, D), the error ratio
        (R,))."""
        # stage-major (1 + stages, R, D): each combination of stages is one (stages) x (R D) product
        k = y0.new_empty(self.method.stages + 1, len(rows), self.size)
        k[0] = y0
        k[1] = f0
        rows_by_stage = k.view(len(k), -1)  # (1 + stages, R D): a combination of stages is one vector product
        stage_rows = k.unbind(0) if self.writes_out else ()  # the stages' outputs for func(out=), views in one op
        shape = tuple(y0.shape)  # view(*ints): a torch.Size argument costs a run alone 2 us more a call
        for i, (t, beta) in enumerate(zip(stage_times, self._beta)):
            yi = self._combination(y0, h, beta, rows_by_stage[1:i + 2], shape)
            if self.writes_out:
                self.func(t if t.dtype == yi.dtype else t.to(yi.dtype), yi, rows, out=stage_rows[i + 2])
            else:
                k[i + 2] = self._evaluate(t, yi, rows)
        y1 = yi if self.method.fsal else self._combination(y0, h, self._c_sol, rows_by_stage[1:], shape)
        error = self._combination(y0, h, self._c_error, rows_by_stage[1:], shape, with_start=False)
        return y1, k, self.norm(error / (self.atol + self.rtol * torch.maximum(y0.abs(), y1.abs())))

    @staticmethod
    def _combination(y0: torch.Tensor, h: torch.Tensor | float, weights: torch.Tensor, stages: torch.Tensor,
                     shape: tuple[int, ...], with_start: bool = True) -> torch.Tensor:
        """y0 + h (weights @ stages) (or h (weights @ stages) without y0), (R, D), from the tableau row ``weights``
        (1, s) and the stages as rows (s, R D). The scaling and the sum stay two ops, each rounded once: a fused
        one (addcmul, add's alpha) rounds alike only on some of its loops, and a run of a batch then steps
        differently from the same run alone (measured: 1.7e-9 apart after 1 s of a sines-probe sweep)."""
        combined = torch.mm(weights, stages).view(*shape)
        return y0 + h * combined if with_start else h * combined

    def _attempt_and_rule(self, rows: torch.Tensor, every: bool) -> tuple[torch.Tensor, ...]:
        """:meth:`_attempt`, then the accept test and the next step: (t0, dt, t1, y1, f1, rows, accept (R,),
        next dt (R,), flags (any step underflows, every one accepted)), in tensors only (one compiled graph)."""
        t0, dt, t1, y1, f1, k, ratio = self._attempt(rows, every)
        accept = ((ratio <= 1) & (dt <= self.max_step)) | (dt <= self.min_step)
        flags = torch.stack([self._stalled(t0, dt, t1).any(), accept.all()])
        return t0, dt, t1, y1, f1, k, accept, self._next_step(dt, ratio), flags

    def _stalled(self, t0: torch.Tensor, dt: torch.Tensor, t1: torch.Tensor) -> torch.Tensor:
        """(R,) bool: the step no longer moves the time, is below the resolution of :meth:`span`, or is NaN (an error
        ratio that overflowed: the step would shrink to NaN and be rejected forever)."""
        return ~(t1 > t0) | ~(dt >= self._floor)

    def _attempt_every(self, rows: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self._attempt_and_rule(rows, True)

    def _next_step(self, dt: torch.Tensor, ratio: torch.Tensor) -> torch.Tensor:
        """torchdiffeq's _optimal_step_size, per run: min(ifactor, max(safety / ratio^(1/order), 1 or dfactor)),
        ifactor where ratio = 0 (there safety / 0 = inf, which the clamp turns into ifactor; NaN stays NaN)."""
        shrink = torch.where(ratio < 1, 1.0, torch.full_like(ratio, self.dfactor))
        factor = torch.maximum(self.safety / ratio ** (1.0 / self.method.order), shrink).clamp(max=self.ifactor)
        return (dt * factor).clamp(self.min_step, self.max_step)

    def _dense(self, runs: torch.Tensor, times: torch.Tensor, columns: Columns = None) -> torch.Tensor:
        """The states of ``runs`` (R,) at their own ``times`` (R, K) from their last accepted steps: (R, K, D), one
        product per run from its rows (y0, stages) (a run without a step yet: its state); only ``columns`` of D where
        given (gathering every column of a batch's rows, Gamma's included, was most of the dense output's time)."""
        t0, t1 = self.t0[runs, None], self.t1[runs, None]
        h = t1 - t0  # (R, 1)
        stepped = h > 0
        x = torch.where(stepped, (times - t0) / torch.where(stepped, h, 1.0), 1.0)  # (R, K)
        powers = torch.stack([torch.ones_like(x), x, x, x, x], dim=-1).cumprod(dim=-1)  # as powers_of, in tensors
        weights = powers.to(self.rows.dtype) @ self._interpolant  # (R, K, 1 + stages)
        weights[..., 1:] *= h[..., None].to(weights.dtype)
        if len(runs) == self.batch:  # every run, in order (runs come sorted and distinct)
            rows = self.rows if columns is None else self.rows[:, :, columns]
        elif columns is None and 2 * len(runs) >= self.batch:  # most runs' whole states: the product over every
            # run's rows, the others' weights zero (gathering most runs' rows cost four times that product: a 256-run
            # IBVS batch's whole states)
            every = weights.new_zeros(self.batch, *weights.shape[1:])
            every[runs] = weights
            weights = every
            rows = self.rows
        else:
            rows = _columns_of(self.rows, runs, columns, axis=1)
        dense = weights @ rows.transpose(0, 1)  # (R, K, 1 + stages) @ (R, 1 + stages, D)
        if weights.shape[0] != len(runs):
            dense = dense[runs]
        if bool(stepped.all()):
            return dense
        held = _columns_of(self.y1, runs, columns)[:, None]
        return torch.where(stepped[..., None], dense, held)

    # --- driving ------------------------------------------------------------------------------------------------
    def restart(self, t: float | torch.Tensor, y: torch.Tensor, runs: torch.Tensor | None = None) -> None:
        """Runs ``runs`` (all: None) go on from states ``y`` (R, D) at time t (one for all, or (R,)) with a fresh
        slope and their steps."""
        runs = torch.arange(self.batch, device=y.device) if runs is None else runs
        if not len(runs):
            return
        t_rows = (t.to(self.t1.dtype) if isinstance(t, torch.Tensor)
                  else torch.full((len(runs),), float(t), dtype=self.t1.dtype, device=y.device))
        self.t0[runs], self.t1[runs], self.y1[runs] = t_rows, t_rows, y
        self.f1[runs] = self._evaluate(t_rows, y, runs)

    def advance(self, times: Sequence[float], active: torch.Tensor | None = None) -> torch.Tensor:
        """The states at increasing ``times`` (after each run's last output), (T, B, D): each active run steps until
        its own steps have passed the last time; an inactive run holds its state."""
        return self.advance_through(times, active)[0]

    def advance_through(self, times: Sequence[float], active: torch.Tensor | None = None,
                        columns: torch.Tensor | None = None, ends: Sequence[int] = (),
                        at_end: EndHook | None = None,
                        start: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`advance` through several segments at once: (the states' ``columns`` (all: None) at every time,
        (T, B, D'), the whole states at the time positions ``ends`` (E, B, D), and each run's proposed step and
        counts there (E, B, 3), what :meth:`rewind` takes back).

        ``ends`` are the positions in ``times`` where a segment ends; a run's ``max_num_steps`` counts its step
        attempts within one segment (from one end to the next), whatever the number of segments asked for.

        ``at_end(runs, j, out, kept)``, where given, settles the runs ``runs`` (R,) at their segment ends ``j``
        (R,) as each run reaches its own (:meth:`_settle_ends`), with the outputs so far (the first and second of
        what this returns): it returns which of them restart there, their right-hand side changed (their later
        outputs are taken again), and which freeze, holding their state at the segment's start from then on
        (``start`` (B, D): the states at ``times``' start, for the first segment). When it is called, every earlier
        call's restarts and freezes are in the outputs: a segment every run has settled is final there."""
        count, device, alone = len(times), self.y1.device, self.batch == 1
        columns = _as_index(columns)
        self.span(times[0], times[-1])
        active = torch.ones(self.batch, dtype=torch.bool, device=device) if active is None else active
        # a run alone steps through Python lists of its times and ends (_advance_alone), tensors of them unused
        end_index = None if alone else torch.tensor(list(ends), dtype=torch.long, device=device)
        width = self.size if columns is None else self.y1[:1, columns].shape[1]
        sink = _Outputs(self.y1.new_empty(count, self.batch, width), columns, end_index,
                        self.y1.new_empty(len(ends), self.batch, self.size),
                        torch.zeros(len(ends), self.batch, 3, dtype=self.t1.dtype, device=device))
        held = (~active).nonzero().flatten()
        if len(held):  # every active run writes each of its times
            sink.out[:, held] = self.y1[held] if columns is None else self.y1[held][:, columns]
            sink.kept[:, held] = self.y1[held]
            sink.kept_steps[:, held] = self._steps(held).to(sink.kept_steps)
        if alone:  # a run alone: the same loop in Python numbers
            if bool(active[0]):
                self._advance_alone(sink, list(times), list(ends))
            return sink.out, sink.kept, sink.kept_steps
        grid = torch.tensor(list(times), dtype=self.t1.dtype, device=device)
        done = torch.zeros(self.batch, dtype=torch.long, device=grid.device)  # times output per run
        attempts = torch.zeros(self.batch, dtype=torch.long, device=grid.device)  # in the run's current segment
        segment = torch.zeros(self.batch, dtype=torch.long, device=grid.device)  # ends each run has passed
        ending = None
        if at_end is not None:  # the hook freezes runs: a mask of this call's own
            if start is None:
                raise ValueError("advance_through: at_end needs start, the states at the first time")
            active = active.clone()
            ending = _Ending(at_end, start, grid, active, done, attempts, segment)
        first = active.nonzero().flatten()
        self.emit(sink, grid, first, done)
        if ending is not None:
            self._settle_ends(sink, ending, first)
        while True:
            rows = (active & (done < count)).nonzero().flatten()
            if not len(rows):
                return sink.out, sink.kept, sink.kept_steps
            if len(end_index):  # a run past a segment's end has that segment's budget afresh
                passed = torch.searchsorted(end_index, done[rows])  # the ends before each run's next time
                attempts[rows] = torch.where(passed > segment[rows], 0, attempts[rows])
                segment[rows] = passed
            if bool((attempts[rows] >= self.max_num_steps).any()):
                stalled = rows[attempts[rows] >= self.max_num_steps].tolist()
                raise SolverStalled.too_many_steps(self.max_num_steps, stalled)
            taken = self.step(rows)
            attempts[rows] += 1
            self.emit(sink, grid, taken, done)
            if ending is not None:
                self._settle_ends(sink, ending, taken)

    def _settle_ends(self, sink: _Outputs, ending: _Ending, runs: torch.Tensor) -> None:
        """The segment ends that the runs ``runs`` passed with their last steps, each run's in order, settled by
        ``ending.hook``. A run that restarts at an end goes back there: its proposed step and counts as they were
        there (:meth:`rewind`), its state there, and its outputs beyond it taken again; a run that freezes holds its
        state at the segment's start in every later output."""
        ends, done, settled = sink.ends, ending.done, ending.settled
        while len(runs):
            reached = torch.searchsorted(ends, done[runs])  # the ends each has passed: those before its next time
            due = reached > settled[runs]
            if not bool(due.any()):
                return
            runs = runs[due]
            j = settled[runs]
            restart, freeze = ending.hook(runs, j, sink.out, sink.kept)
            settled[runs] = j + 1
            if bool(freeze.any()):
                frozen, at = runs[freeze], j[freeze]
                held = torch.where((at > 0)[:, None], sink.kept[(at - 1).clamp(min=0), frozen], ending.start[frozen])
                from_time = torch.where(at > 0, ends[(at - 1).clamp(min=0)] + 1, 0)  # the segment's first time
                later = torch.arange(len(sink.out), device=done.device)[:, None] >= from_time[None]  # (T, R)
                shown = held if sink.columns is None else held[:, sink.columns]
                sink.out[:, frozen] = torch.where(later[..., None], shown[None], sink.out[:, frozen])
                later_ends = torch.arange(len(ends), device=done.device)[:, None] >= at[None]  # (E, R)
                sink.kept[:, frozen] = torch.where(later_ends[..., None], held[None], sink.kept[:, frozen])
                self.y1[frozen] = held
                ending.active[frozen] = False
            if bool(restart.any()):
                again, at = runs[restart], j[restart]
                self.rewind(again, sink.kept_steps[at, again])
                self.restart(ending.grid[ends[at]], sink.kept[at, again], again)
                done[again] = ends[at] + 1
                ending.attempts[again], ending.segment[again] = 0, at + 1  # the next segment's budget, afresh
            runs = runs[~restart & ~freeze]  # those that went on may have passed further ends in the same step

    def _advance_alone(self, sink: _Outputs, times: list[float], ends: list[int]) -> None:
        """:meth:`advance_through`'s loop for a batch of one run, with its counts, times and the dense output's
        weights in Python numbers: the loop's tensor bookkeeping for a batch (masks, nonzero, per-run indexing)
        cost a run alone more per step than the step's own combinations of stages."""
        run = torch.zeros(1, dtype=torch.long, device=self.y1.device)
        t0, t1, dt, floor = float(self.t0[0]), float(self.t1[0]), float(self.dt[0]), float(self._floor)
        done = self._emit_alone(sink, run, times, ends, 0, t0, t1)
        attempts = segment = 0
        while done < len(times):
            passed = bisect.bisect_left(ends, done)  # the ends before the next time: a new segment's budget
            if passed > segment:
                attempts, segment = 0, passed
            if attempts >= self.max_num_steps:
                raise SolverStalled.too_many_steps(self.max_num_steps, [0])
            reached, dt = self._step_alone(run, t1, dt, floor)
            attempts += 1
            if reached is not None:
                t0, t1 = t1, reached
                done = self._emit_alone(sink, run, times, ends, done, t0, t1)

    def _step_alone(self, run: torch.Tensor, t0: float, dt: float, floor: float) -> tuple[float | None, float]:
        """:meth:`step` of a batch of one run ``run`` (1,) from its time t0 with the proposed step dt: the times,
        the accept test and the step rule in Python floats, with the tensor rule's results (NaN stays NaN through
        the clamps). Returns (the time reached, None where the step was rejected; the next proposed step)."""
        dt = min(max(dt, self.min_step), self.max_step)
        t1 = t0 + dt
        time = self.t1.dtype
        # the stages' times as one tensor, (1,) rows of it: one op where a torch.full per stage was six
        times = torch.tensor([[t1 if alpha == 1.0 else t0 + alpha * dt] for alpha in self.method.alpha], dtype=time,
                             device=self.y1.device).unbind(0)
        y1, k, ratio = self._stages(self.y1, self.f1, dt, times, run)
        ratio = float(ratio)  # the step's one synchronisation
        if not (t1 > t0 and dt >= floor):
            raise SolverStalled(NON_FINITE if math.isnan(dt) else f"underflow in dt {dt:.3g}", [0])
        accept = (ratio <= 1 and dt <= self.max_step) or dt <= self.min_step
        if math.isnan(ratio):
            dt_next = math.nan
        else:  # _next_step's arithmetic: a tensor's safety / r is safety * (1 / r), inf at r = 0 (then ifactor)
            shrink = 1.0 if ratio < 1 else self.dfactor
            grow = self.safety * (1.0 / ratio ** (1.0 / self.method.order)) if ratio > 0 else math.inf
            dt_next = min(max(dt * min(max(grow, shrink), self.ifactor), self.min_step), self.max_step)
        self.dt.fill_(dt_next)
        if not accept:
            self.rejected += 1
            return None, dt_next
        self.t0.fill_(t0)
        self.t1.fill_(t1)
        self.y1, self.f1, self.rows = y1, k[-1], k
        self.accepted += 1
        return t1, dt_next

    def _emit_alone(self, sink: _Outputs, run: torch.Tensor, times: list[float], ends: list[int],
                    done: int, t0: float, t1: float) -> int:
        """:meth:`emit` for the batch's one run ``run`` (1,): the times from ``done`` on that its last step, on
        [t0, t1], reaches (consecutive ones); returns the new ``done``."""
        upto = bisect.bisect_right(times, t1, lo=done)
        if upto == done:
            return done
        dense = self.dense_alone(t0, t1, times[done:upto])  # (T', D): whole states, for the ends among them
        sink.out[done:upto, 0] = dense if sink.columns is None else dense[:, sink.columns]
        first, last = bisect.bisect_left(ends, done), bisect.bisect_left(ends, upto)
        for j in range(first, last):  # the segment ends reached: whole states and the step there
            sink.kept[j, 0] = dense[ends[j] - done]
        if last > first:
            sink.kept_steps[first:last, 0] = self._steps(run).to(sink.kept_steps)
        return upto

    def dense_alone(self, t0: float, t1: float, times: list[float]) -> torch.Tensor:
        """:meth:`_dense` of a batch of one run at a few ``times``, (T, D), from its last accepted step on [t0, t1],
        its weights in Python floats (the shared step's solver, whose one run is a whole batch, reads it too)."""
        if t1 == t0:  # no step yet (or just restarted): its state
            return self.y1[0].expand(len(times), -1)
        h = t1 - t0
        powers = [powers_of(x) for x in ((t - t0) / h for t in times)]
        weights = torch.tensor(powers, dtype=self.rows.dtype, device=self.rows.device) @ self._interpolant
        weights[:, 1:] *= h
        return weights @ self.rows[:, 0]

    def span(self, start: float, end: float) -> None:
        """Steps are about to go from ``start`` to ``end``: a step below the time resolution there (machine epsilon
        times the larger magnitude) is a stall, raised by :meth:`step`."""
        self._floor.fill_(torch.finfo(self._floor.dtype).eps * max(abs(float(start)), abs(float(end))))

    def _steps(self, runs: torch.Tensor) -> torch.Tensor:
        """(R, 3): the proposed step and the accepted and rejected counts of ``runs``."""
        return torch.stack([self.dt[runs], self.accepted[runs].to(self.dt), self.rejected[runs].to(self.dt)], dim=1)

    def rewind(self, runs: torch.Tensor, steps: torch.Tensor) -> None:
        """Runs ``runs`` (R,) take back the proposed step and the counts ``steps`` (R, 3) they had at an earlier
        time (what :meth:`advance_through` gave at one of its ends): before a restart there,
        so that the steps they took beyond it neither change their next step nor count."""
        self.dt[runs] = steps[:, 0].to(self.dt)
        self.accepted[runs] = steps[:, 1].round().long()
        self.rejected[runs] = steps[:, 2].round().long()

    def snapshot(self) -> dict[str, torch.Tensor]:
        """Copies of everything the stepper carries (times, states, slopes, steps, last steps' rows, counters):
        :meth:`restore` takes it back, and a checkpoint saves it."""
        return copies(self, self.CARRIED)

    def restore(self, snapshot: dict[str, torch.Tensor]) -> None:
        """Go back to a :meth:`snapshot`."""
        load_copies(self, snapshot, self.CARRIED, "snapshot")

    def step(self, rows: torch.Tensor) -> torch.Tensor:
        """One step attempt of the runs ``rows`` (R,), each with its own step; returns the runs that accepted theirs
        (their state, time and dense output moved on). A step that no longer moves a run's time, or one below the
        resolution of the times being advanced through (:meth:`span`), is a stall."""
        every = len(rows) == self.batch
        if every and self._compiled_attempt is not None:
            t0, dt, t1, y1, f1, k, accept, next_dt, flags = self._compiled_attempt(rows)
            self.compiled_evaluations += len(self.method.alpha)
        else:
            t0, dt, t1, y1, f1, k, accept, next_dt, flags = self._attempt_and_rule(rows, every)
        underflow, accepted_all = flags.tolist()  # the step's one synchronisation
        if underflow:
            stalled = self._stalled(t0, dt, t1)
            smallest = float(dt[stalled].nan_to_num(nan=-math.inf).min())
            reason = NON_FINITE if smallest == -math.inf else f"underflow in dt {smallest:.3g}"
            raise SolverStalled(reason, rows[stalled].tolist())
        if every and accepted_all:  # the usual step of a calm batch: no indexing
            self.dt, self.t0, self.t1, self.y1, self.f1, self.rows = next_dt, self.t1, t1, y1, f1, k
            self.accepted += 1
            return rows
        if every:  # the step's rows become the batch's, the few runs that rejected theirs copied back into them
            kept = (~accept).nonzero().flatten()  # (copying the accepted runs' rows instead: most of a big batch)
            k[:, kept] = self.rows[:, kept]  # f1 is k[-1]: its rows of those runs then are the slopes they had
            y1[kept], f1[kept] = self.y1[kept], self.f1[kept]
            self.t0, self.t1 = torch.where(accept, self.t1, self.t0), torch.where(accept, t1, self.t1)
            self.dt, self.y1, self.f1, self.rows = next_dt, y1, f1, k
            self.accepted += accept
            self.rejected += ~accept
            return rows[accept]
        self.dt[rows] = next_dt
        if accepted_all:  # some of the runs, every one accepted: no mask
            self.t0[rows], self.t1[rows] = self.t1[rows], t1
            self.y1[rows], self.f1[rows], self.rows[:, rows] = y1, f1, k
            self.accepted[rows] += 1
            return rows
        taken = rows[accept]
        self.rejected[rows[~accept]] += 1
        if len(taken):
            self.t0[taken], self.t1[taken] = self.t1[taken], t1[accept]
            self.y1[taken], self.f1[taken], self.rows[:, taken] = y1[accept], f1[accept], k[:, accept]
            self.accepted[taken] += 1
        return taken

    def emit(self, out: torch.Tensor | _Outputs, grid: torch.Tensor, runs: torch.Tensor, done: torch.Tensor) -> None:
        """Write into ``out`` (T, B, D) (or :class:`_Outputs`) the dense output of ``runs`` at the times of ``grid``
        (T,) their last steps reach, from index ``done[run]`` on, and move ``done`` past them. Each run's own
        times: runs that go through a window's segments each at its own pace reach times far apart."""
        if not len(runs):
            return
        first = done[runs]
        counts = (torch.searchsorted(grid, self.t1[runs], right=True) - first).clamp(min=0)  # times each reached
        some = counts > 0
        if not bool(some.any()):
            return
        runs, first, counts = runs[some], first[some], counts[some]
        offsets = torch.arange(int(counts.max()), device=grid.device)
        reached = offsets[None] < counts[:, None]  # (R, K): which of each run's next K times it reached
        positions = (first[:, None] + offsets[None]).clamp(max=len(grid) - 1)
        sink = out if isinstance(out, _Outputs) else _Outputs(out)
        # a small batch's whole states cost less than a second call for the ends' (a run alone: 4 % of its time)
        whole_once = sink.columns is None or len(runs) * self.size <= 4096
        dense = self._dense(runs, grid[positions], None if whole_once else sink.columns)  # (R, K, D or D')
        # the (run, time) pairs reached, as rows r K + k of (R K, ...) views: index_select and index_copy_ on rows
        # where indexing by two index tensors took twice as long (a 1024-run batch emits at every step)
        width = positions.shape[1]
        flat = reached.flatten().nonzero().flatten()
        values = dense.reshape(-1, dense.shape[-1]).index_select(0, flat)
        if whole_once and sink.columns is not None:
            values = values[:, sink.columns]
        at, of = positions.flatten().index_select(0, flat), runs.index_select(0, flat // width)
        sink.out.view(-1, sink.out.shape[-1]).index_copy_(0, at * self.batch + of, values)
        if len(sink.ends):
            end = torch.where(reached, sink.end_of[positions], -1)  # (R, K): the segment end at each time, or -1
            at_ends = end >= 0
            if bool(at_ends.any()):
                if whole_once:  # the ends are among the times just computed
                    which = at_ends.nonzero()
                    rows, where = runs[which[:, 0]], end[which[:, 0], which[:, 1]]
                    whole = dense[which[:, 0], which[:, 1]]
                else:  # the whole states at each run's ends only, its ends first in its row
                    some = at_ends.any(dim=1)
                    first_ends = torch.argsort((~at_ends[some]).to(torch.int8), dim=1, stable=True)
                    first_ends = first_ends[:, :int(at_ends.sum(dim=1).max())]  # (R', K')
                    ended = at_ends[some].gather(1, first_ends)
                    whole = self._dense(runs[some], grid[positions[some].gather(1, first_ends)])  # (R', K', D)
                    which = ended.nonzero()
                    rows = runs[some][which[:, 0]]
                    where = end[some].gather(1, first_ends)[which[:, 0], which[:, 1]]
                    whole = whole[which[:, 0], which[:, 1]]
                sink.kept[where, rows] = whole
                sink.kept_steps[where, rows] = self._steps(rows).to(sink.kept_steps)
        done[runs] += counts


EndHook = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


@dataclass
class _Ending:
    """What :meth:`AdaptiveStepper._settle_ends` reads and changes of one :meth:`~AdaptiveStepper.advance_through`
    call: the hook, the states at its start, its times, and its per-run masks and counters (changed in place)."""

    hook: EndHook
    start: torch.Tensor
    grid: torch.Tensor
    active: torch.Tensor
    done: torch.Tensor
    attempts: torch.Tensor
    segment: torch.Tensor

    def __post_init__(self):
        self.settled = torch.zeros_like(self.done)  # the ends each run has settled


class _Outputs:
    """What :meth:`AdaptiveStepper.advance_through` fills: some ``columns`` (all: None) of the states at every time
    (T, B, D'), and at the segments' ends (positions ``ends``) the whole states (E, B, D) and each run's proposed
    step and counts then (E, B, 3)."""

    def __init__(self, out: torch.Tensor, columns: Columns = None, ends: torch.Tensor | None = None,
                 kept: torch.Tensor | None = None, kept_steps: torch.Tensor | None = None):
        self.out, self.columns, self.kept, self.kept_steps = out, columns, kept, kept_steps
        self.ends = torch.zeros(0, dtype=torch.long, device=out.device) if ends is None else ends

    @functools.cached_property
    def end_of(self) -> torch.Tensor:
        """Each time's segment end, or -1 (T,): made once a batch's step reaches an end (a run alone never asks)."""
        end_of = torch.full((len(self.out),), -1, dtype=torch.long, device=self.out.device)
        end_of[self.ends] = torch.arange(len(self.ends), device=self.out.device)
        return end_of
