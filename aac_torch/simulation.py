"""Integration of the closed loop with torchdiffeq, segment by segment between history-stack recordings.

The stack changes only at recording times t_k = k dt_stack, so the right-hand side is smooth on each segment
[t_(k-1), t_k] and an adaptive solver integrates it without crossing a jump. Each segment asks the solver for the
sampling grid (for outputs) and for the stencil times of the derivative estimate at t_k, all dense output.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import numbers
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, NamedTuple

import numpy as np
import torch
from aac_torch.checkpoint import Checkpoint
from aac_torch.closed_loop import ClosedLoop, Held, State, on_grid
from aac_torch.divergence import Limits
from aac_torch.probing import probed
from aac_torch.errors import ConfigError, check_count, check_gains, described
from aac_torch.integration import PerRunSolver, SegmentSolver, SharedStepSolver, is_adaptive
from aac_torch.learning.history_stack import HistoryStack, StackRows
from aac_torch.stepper import SolverStalled, compiled
from aac_torch.sample_store import Samples, SampleStore

SOLVERS = ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun", "rk4", "midpoint", "euler", "explicit_adams",
           "implicit_adams")
FIXED_STEP_SOLVERS = ("rk4", "midpoint", "euler", "explicit_adams", "implicit_adams")
# A run evaluates the laws at every sample time and TensorBoard logs each: past 1e8 of them (or of the history
# stack's segments) a run takes days, and its sample grid alone would fill the memory
MAX_SAMPLE_TIMES = 10 ** 8
# the simulation rounds its times to 1e-12 s (_TIME_DECIMALS): a finer sampling grid would blur
MIN_DT_SAMPLE = 1e-9
_TIME_DECIMALS = 12  # times closer than 1e-12 s are one time


def check_finest(t_final: float, dt_sample: float) -> None:
    """A ConfigError on ``dt_sample`` finer than :data:`MIN_DT_SAMPLE` or than t_final / :data:`MAX_SAMPLE_TIMES`:
    its grid of times is allocated before the first step (1e-12 s in a 12 s run: 12 TB)."""
    finest = max(MIN_DT_SAMPLE, t_final / MAX_SAMPLE_TIMES)
    if dt_sample < finest:
        raise ConfigError("dt_sample", f"a sampling interval of at least {finest:.3g} s (at most "
                          f"{MAX_SAMPLE_TIMES:.0e} sample times in t_final = {t_final:g} s, none finer than "
                          f"{MIN_DT_SAMPLE:g} s)", dt_sample)

Callback = Callable[[Samples], None]


_OPTION_RANGES = {"max_step": (lambda v: v > 0, "a positive step, or inf (no bound)"),
                  "safety": (lambda v: 0 < v <= 1, "a factor in (0, 1]"),
                  "dfactor": (lambda v: 0 < v <= 1, "a factor in (0, 1]"),
                  "ifactor": (lambda v: 1 <= v < math.inf, "a finite factor >= 1")}


def _check_options(options: dict[str, Any], method: str, carried: bool) -> None:
    """The numeric options of the solvers, each on its own name; with a carried solver (the project's stepper) only
    those it knows (the others are torchdiffeq's, for ``continued: false``)."""
    if method in FIXED_STEP_SOLVERS:
        check_gains(positive={"step_size": options.get("step_size")})
    if "max_num_steps" in options:
        check_count("max_num_steps", options["max_num_steps"])
    if "first_step" in options:
        check_gains(positive={"first_step": options["first_step"]})
    if "min_step" in options:
        check_gains(non_negative={"min_step": options["min_step"]})
    for name, (valid, expected) in _OPTION_RANGES.items():
        value = options.get(name, 1.0)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not valid(float(value)):
            raise ConfigError(name, expected, value)
    unknown = sorted(set(options) - set(PerRunSolver.OPTIONS)) if carried else []
    if unknown:
        raise ConfigError(unknown[0], f"an option of the project's solver, one of {list(PerRunSolver.OPTIONS)} "
                          "(torchdiffeq's other options need solver.continued: false)", options[unknown[0]])


@dataclass
class SolverSettings:
    """The torchdiffeq solver of a run: method, tolerances and options, and how it is carried across the segments.

    Adaptive methods use rtol and atol; fixed-step ones need ``options.step_size``.

    Parameters
    ----------
    method : str
        The torchdiffeq method: an adaptive one (``dopri5``, ``dopri8``, ``bosh3``, ``fehlberg2``, ``adaptive_heun``)
        or a fixed-step one (``rk4``, ``midpoint``, ``euler``, ``explicit_adams``, ``implicit_adams``).
    rtol : float
        The relative tolerance of an adaptive method (unused by fixed-step methods).
    atol : float
        The absolute tolerance of an adaptive method (unused by fixed-step methods).
    options : Mapping[str, Any]
        torchdiffeq's options of the method, such as ``max_num_steps`` or a fixed-step method's ``step_size``.
        max_num_steps bounds the steps of one segment between stack recordings: a run that needs more is stiff
        beyond use (a blow-up) and ends as diverged instead of stalling.
    continued : bool
        Whether an adaptive solver is carried across stack recordings and restarted only where the stack changed;
        false restarts it every segment (a fixed-grid method always starts afresh).
    compile : bool
        Whether each step is one compiled graph (torch.compile; needs an adaptive method and continued: true). It
        compiles for seconds on its first run, then a paper run is several times faster.
    per_run : bool
        Whether each run of a batch keeps its own time and step size (the project's stepper: a run that turns stiff
        costs its own steps); false shares one step across the batch (torchdiffeq's norm over the whole batch). With
        ``compile`` the step is shared.
    """

    method: str = "dopri5"
    rtol: float = 1e-7
    atol: float = 1e-9
    options: Mapping[str, Any] = field(default_factory=dict)
    continued: bool = True  # an adaptive solver is carried across recordings, restarted only where the stack changed
    compile: bool = False  # each step of the continued solver one compiled graph (integration.compiled)
    per_run: bool = True  # each run of a batch its own step size (the project's stepper); false: one shared step

    def __post_init__(self):
        if self.method not in SOLVERS:
            raise ConfigError("method", f"one of {list(SOLVERS)}", self.method)
        check_gains(positive={"rtol": self.rtol, "atol": self.atol})
        if not self.rtol < 1:
            raise ConfigError("rtol", "a relative tolerance below 1", self.rtol)
        if not isinstance(self.options or {}, Mapping):
            raise ConfigError("options", "a mapping of the solver's options", self.options)
        try:
            _check_options(dict(self.options or {}), self.method, self.carried)
        except ConfigError as error:
            raise error.within("options") from None
        if not isinstance(self.continued, bool):
            raise ConfigError("continued", "true or false", self.continued)
        if not isinstance(self.per_run, bool):
            raise ConfigError("per_run", "true or false", self.per_run)
        if not isinstance(self.compile, bool):
            raise ConfigError("compile", "true or false", self.compile)
        if self.compile and not self.carried:
            raise ConfigError("compile", "false, or an adaptive method with continued: true",
                              f"{self.compile} with {self.method}, continued {self.continued}")

    @property
    def carried(self) -> bool:
        """Whether one solver is carried across the segments (an adaptive method with ``continued``)."""
        return self.continued and is_adaptive(self.method)

    def solver_for(self, system: ClosedLoop, run: RunState, t0: float,
                   state: State) -> PerRunSolver | SharedStepSolver | SegmentSolver:
        """The integrator of ``system`` for ``run``: per-run steps for an adaptive method carried across segments
        (eager), the shared-step carried solver for ``compile``, ``odeint`` per segment otherwise."""
        options = dict(self.options or {})
        if self.carried and self.per_run and not self.compile:
            return PerRunSolver(_RowRates(system, run), t0, tuple(state), self.method, self.rtol, self.atol, options,
                                run.active, light=[name != "Gamma" for name in State._fields])
        if self.carried:
            return SharedStepSolver(_BatchRates(system, run), t0, tuple(state), self.method, self.rtol, self.atol,
                                    options, self.compile)
        return SegmentSolver(_BatchRates(system, run), t0, tuple(state), self.method, self.rtol, self.atol, options)


@dataclass
class RunState:
    """What a simulation changes besides the ODE state, held by the run and passed explicitly: the history stack,
    the mask of runs still integrated (a diverged run is frozen) and the count of right-hand-side evaluations."""

    stack: HistoryStack
    active: torch.Tensor  # (B,) bool
    nfe: int = 0
    held: Held | None = None  # what a sampled-data controller holds (closed_loop.Held), (B, ...) each

    @classmethod
    def start(cls, system: ClosedLoop, batch_size: int, device: torch.device) -> RunState:
        return cls(system.new_stack(batch_size), torch.ones(batch_size, dtype=torch.bool, device=device))


class _RowRates:
    """The closed loop's rates on the rows of some runs, ``(t (R,), state (R, ...), runs (R,))``, for the per-run
    solver: per-run parameters (the stack's sums, the plant's true theta) follow the rows."""

    def __init__(self, system: ClosedLoop, run: RunState):
        self.system, self.run = system, run

    def __call__(self, t: torch.Tensor, parts: tuple[torch.Tensor, ...],
                 runs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        self.run.nfe += 1
        state, held, rows = State(*parts), self.run.held, runs.shape[0]  # (Tensor.__len__ is a Python call)
        if rows == 1:  # one row: its time as the 0-d time of every row, which the probe takes in Python floats
            t = t[0]
        if rows == self.run.active.shape[0]:  # every run: no gathering
            return self.system.rates(t, state, self.run.stack, held)
        with self.system.for_runs(runs):
            return self.system.rates(t, state, self.run.stack.rows(runs), None if held is None else held.rows(runs))


class _BatchRates:
    """The closed loop's rates on the whole batch ``(t, state)``, zero for frozen runs: the shared-step solvers'
    right-hand side. Its ``nfe`` is the run's count (a compiled step adds its stages to it)."""

    def __init__(self, system: ClosedLoop, run: RunState):
        self.system, self.run = system, run

    @property
    def nfe(self) -> int:
        return self.run.nfe

    @nfe.setter
    def nfe(self, value: int) -> None:
        self.run.nfe = value

    def __call__(self, t: torch.Tensor, parts: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
        # the one place that knows of solver.compile: a compiled graph counts its evaluations elsewhere, masks the
        # frozen runs without a branch on their values, and reads the stack with its flags at their general values
        # (some run excited, not every one), so that one graph serves every state of the stack instead of three
        compiling = torch.compiler.is_compiling()
        if not compiling:
            self.run.nfe += 1
        stack = self.run.stack
        if compiling:
            stack = StackRows(stack.information, stack.correlation, stack.excited, False, True)
        rates = self.system.rates(t, State(*parts), stack, self.run.held)
        active = self.run.active
        if not compiling and bool(active.all()):
            return rates
        return tuple(torch.where(active.view(-1, *[1] * (r.ndim - 1)), r, 0.0) for r in rates)


@dataclass
class SimulationResult:
    samples: Samples  # the sampled signals, "t" (T,) and (B, T, ...), with "valid" (B, T): see valid_mask
    final_state: State
    status: str  # "ok", "diverged" or "interrupted"
    t_final: float
    nfe: int
    wall_time_s: float
    message: str = ""
    run_status: list[str] = field(default_factory=list)  # per run: "ok", "diverged" or "interrupted"
    divergence: list[dict] = field(default_factory=list)  # per diverged run: run, time, quantities
    stack: HistoryStack | None = None  # the history stack at the end
    accepted_steps: list[int] | None = None  # per run, where each run has its own steps (the per-run solver)
    # (when checkpoints were asked for) where an interrupted run can go on from; for a run that reached t_final, its
    # end: a run whose outputs were interrupted while written is resumed from there, to write them again
    checkpoint: Checkpoint | None = None


def divergence_message(divergence: list[dict], most: int = 5) -> str:
    """The status message of diverged runs, from their ``SimulationResult.divergence`` events (the first ``most``)."""
    return "; ".join(f"run {e['run']} at t = {e['time']:.6g} s: {', '.join(e['quantities'])}"
                     for e in divergence[:most]) + (" ..." if len(divergence) > most else "")


def frozen_at(event: Mapping[str, Any], dt_stack: float) -> float:
    """The time a diverged run's state is held from, for one ``SimulationResult.divergence`` event: a run the solver
    stalled on is held where the stall was met (its ``time``); one that crossed a limit at a checked time t, from the
    start of the segment in which it did (the last recording time k dt_stack before t; 0 for a run out of bounds at
    t = 0)."""
    t = float(event["time"])
    if t <= 0 or any(str(why).startswith("solver stalled") for why in event.get("quantities", ())):
        return t
    return round(max(math.ceil(t / dt_stack - 1e-9) - 1, 0) * dt_stack, _TIME_DECIMALS)


def valid_mask(times: torch.Tensor, batch: int, divergence: list[dict], dt_stack: float) -> torch.Tensor:
    """(B, T) bool: True at the samples at which a run was integrated, False at those after it was frozen
    (:func:`frozen_at`), where its samples repeat its held state."""
    valid = torch.ones(batch, times.numel(), dtype=torch.bool, device=times.device)
    for event in divergence:
        valid[event["run"]] &= times <= frozen_at(event, dt_stack) + 1e-9
    return valid


class _NothingLeft(Exception):
    """Every run of the batch has diverged."""


def stacked(states: list[State]) -> State:
    """The states of several instants as one State whose parts have a leading time axis (S, B, ...)."""
    return State(*(torch.stack(parts) for parts in zip(*states)))


def sample(system: ClosedLoop, times: torch.Tensor, states: State, lambda_min: torch.Tensor,
           held: Held | None = None) -> Samples:
    """The logged signals at sampling times: (B, S, ...) each, and "t" (S,).

    ``states`` holds the S instants stacked along a leading axis (S, B, ...) (its Gamma may be None: no signal reads
    it), ``lambda_min`` (B, S) the history stack's lambda_min at each (or (B, 1) for all of them). One evaluation of
    the laws for all S times: the runs' states are laid out run-major in B * S rows (row b * S + s is run b at
    times[s], the layout of ``DriftFreePlant.theta_rows``), each row with its own time. ``held`` (S, B, ...) each is
    what a sampled-data controller held at each instant.
    """
    steps = len(times)
    if not steps:
        return {"t": times}
    batch = states.x.shape[1]
    rows = State(*(None if part is None else part.transpose(0, 1).reshape(batch * steps, *part.shape[2:])
                   for part in states))
    lambda_min = lambda_min.expand(batch, steps)
    if held is not None:
        held = Held(*(part.transpose(0, 1).reshape(batch * steps, *part.shape[2:]) for part in held))
    t = times.repeat(batch)
    s = system.signals(t, rows, held, dynamics=False)
    # the probing signal added to u_hat: u - u_hat where nothing else is between them, not where an actuator clips
    # u or a sampled-data controller holds it (the clipping's or the hold's residual was recorded as the probe)
    probe = s.u - s.u_hat if system.actuator is None and held is None else probed(s.u_hat, system.probe, t) - s.u_hat
    values = {"x": rows.x, "xbar": s.true_xbar, "u": s.u, "u_hat": s.u_hat, "probe": probe,
              "Wc": rows.Wc, "Wa": rows.Wa, "theta_hat": rows.theta_hat, "value": s.value, "bellman_error": s.delta,
              "J": rows.J, "lambda_min": lambda_min.reshape(batch * steps),
              "theta_true": system.plant.true_parameters(rows.x, rows.hidden),
              **system.plant.extra_signals(rows.x, rows.hidden),
              **system.extrapolation_signals(rows._replace(x=s.measured))}
    if system.measurement is not None:
        values["measurement_noise"] = s.measured - rows.x
    if s.disturbance is not None:
        values[f"{system.disturbance.channel}_disturbance"] = s.disturbance
    out = {key: value.reshape(batch, steps, *value.shape[1:]) for key, value in values.items()}
    out["t"] = times
    return out


DIVERGENCE_PARTS = ("x", "Wc", "Wa", "theta_hat", "J")


def state_samples(system: ClosedLoop, states: State) -> Samples:
    """The parts of the state at S instants (S, B, ...) that the divergence check reads at every sample time, as
    (B, S, ...) samples, with xbar. Gamma and the hidden state are left out: a non-finite value there reaches Wc or x
    within a step, and Gamma is the largest part of a batch's state."""
    out = {key: getattr(states, key).transpose(0, 1) for key in DIVERGENCE_PARTS}
    out["xbar"] = out["x"] - system.x_desired
    return out


@dataclass
class _Segment:
    """The times the solver is asked for on (a, b], computed once for the whole run."""

    a: float
    b: float
    request: list[float]  # increasing: the sample times in (a, b], b, and the derivative stencil around record_at
    checked: np.ndarray  # the sample times in (a, b] and b, each checked for divergence
    checked_index: torch.Tensor  # their positions in ``request``
    samples: int  # how many of ``checked`` are sample times (all but b where b is off the sampling grid)
    record_at: float | None  # the recording time, where b is one
    stencil_index: torch.Tensor | None  # positions of the stencil times in ``request``, where b is a recording time
    hold: bool = False  # whether b is a sampling instant of a sampled-data controller


def _grid_between(a: float, b: float, step: float) -> list[float]:
    """The times k * step (rounded like :func:`_grid`) in (a, b]: a few index computations, whatever the horizon."""
    first, last = max(int(math.floor(a / step)) - 1, 0), int(math.floor(b / step + 1e-9)) + 1
    return [time for time in np.round(step * np.arange(first, last + 1), _TIME_DECIMALS).tolist() if a < time <= b]


def _segment(a: float, b: float, dt_sample: float, offsets: np.ndarray, recording: bool, hold: bool,
             latest: float) -> _Segment:
    """The segment (a, b]: its sample times, and the stencil around its recording time where b is one (``latest``:
    the stencil's last offset, ``offsets.max()``, which :func:`_segments` reads once for all its segments). The few
    times of a segment are sorted and found in Python: NumPy's unique, searchsorted and reductions cost several
    microseconds each on such small arrays, a run alone's 200 segments 8 ms (3 % of the WMR paper run)."""
    record_at = b - latest  # the stencil ends at b, inside this segment
    stencil_times = np.round(record_at + offsets, _TIME_DECIMALS).tolist() if recording else []
    in_segment = _grid_between(a, b, dt_sample)
    request = sorted({b, *in_segment, *stencil_times})
    position = {time: index for index, time in enumerate(request)}.__getitem__
    checked = in_segment if b in in_segment else [*in_segment, b]
    return _Segment(float(a), float(b), request, np.array(checked), torch.tensor([position(t) for t in checked]),
                    len(in_segment), float(record_at) if recording else None,
                    torch.tensor([position(t) for t in stencil_times]) if recording else None, hold)


def _segments(t_end: float, dt_stack: float, dt_sample: float, offsets: np.ndarray,
              t_start: float = 0.0, period: float | None = None) -> Iterator[_Segment]:
    """The segments between the stack's recording times k dt_stack (and t_end), from the one that starts at
    ``t_start`` (a recording time) on, each made when the run reaches it, so the time to the first step does not
    grow with the horizon. With a sampled-data controller's ``period`` (which divides dt_stack or is a multiple of
    it: :func:`~aac_torch.closed_loop.check_sample_period`), its sampling instants end segments too (``hold``)."""
    recordings = int(math.floor(t_end / dt_stack + 1e-9))
    latest = float(offsets.max())
    between = 1 if period is None or period >= dt_stack else int(round(dt_stack / period))
    for k in range(int(math.floor(t_start / dt_stack + 1e-9)), recordings + 1):
        a = 0.0 if k == 0 else round(k * dt_stack, _TIME_DECIMALS)
        recording = k < recordings
        b = round((k + 1) * dt_stack, _TIME_DECIMALS) if recording else t_end
        if b <= a:  # t_end is the last recording time: no segment after it
            return
        start = a
        for j in range(1, between):  # the sampling instants inside the recording interval
            end = round(start + j * period, _TIME_DECIMALS)
            if end >= b:
                break
            if end > t_start:  # a resumed run starts at a sampling instant, maybe between two recordings
                yield _segment(max(a, t_start), end, dt_sample, offsets, False, True, latest)
            a = end
        yield _segment(max(a, t_start), b, dt_sample, offsets, recording, period is not None and on_grid(b, period),
                       latest)


def _at(states: State, index: torch.Tensor | int | slice) -> State:
    return State(*(None if part is None else part[index] for part in states))


def _instants(states: State, index: torch.Tensor) -> State:
    """The states at some of the solution's instants, without Gamma: what the divergence check, the samples and the
    stack's candidate read (Gamma is most of a batch's state, and indexing copies)."""
    return _at(states._replace(Gamma=None), index)


class _SegmentEnd(NamedTuple):
    checked: State  # the states at the segment's checked times (S, B, ...), without Gamma
    sampled: State  # the first ``samples`` of them, the ones on the sampling grid
    final: State  # the whole state at b (B, ...)
    bad: torch.Tensor | None  # (B, S) divergence at the checked times (None: none, see :class:`_EndsAhead`)
    newly: torch.Tensor | None  # (B,) runs still integrated that diverged in the segment
    any_newly: torch.Tensor | bool  # 0-d bool
    candidate: tuple | None  # the stack's offer but its time: (regressor, target, best swap or None)


def _segment_end(system: ClosedLoop, limits: Limits, run: RunState) -> Callable[..., _SegmentEnd]:
    """The tensor work at the end of a segment, one function so that ``solver.compile`` makes it one graph:

        (solution (T, B, ...), the state at b, segment, t_record, initial_error, whether the stack is full)
        -> _SegmentEnd
    """

    def segment_end(solution: State, final: State, checked_index: torch.Tensor, samples: int,
                    stencil_index: torch.Tensor | None, t_record: torch.Tensor, initial_error: torch.Tensor,
                    full: bool) -> _SegmentEnd:
        checked = _instants(solution, checked_index)
        bad = limits.exceeded(state_samples(system, checked), initial_error)
        newly = bad.any(dim=1) & run.active
        candidate = None
        if stencil_index is not None:
            regressor, target = system.candidate(t_record, _instants(solution, stencil_index), run.held)
            candidate = (regressor, target, run.stack.best_swap(regressor) if full else None)
        return _SegmentEnd(checked, _at(checked, slice(0, samples)), final, bad, newly, newly.any(), candidate)

    return segment_end


def _buffered_samples(system: ClosedLoop) -> Callable[[torch.Tensor, list[State], list[torch.Tensor]], Samples]:
    """:func:`sample` of the states of several segments, joined along the time axis (one graph with
    ``solver.compile``)."""

    def buffered_samples(times: torch.Tensor, states: list[State], lambda_min: list[torch.Tensor],
                         held: list[Held] | None = None) -> Samples:
        if held is not None:  # each add's held values at each of its instants
            held = [Held(*(part.expand(len(state.x), *part.shape) for part in values))
                    for values, state in zip(held, states)]
        if len(states) == 1:  # a batch's segment alone: no copy
            return sample(system, times, states[0], lambda_min[0], None if held is None else held[0])
        joined = State(*(None if parts[0] is None else torch.cat(parts) for parts in zip(*states)))
        joined_held = None if held is None else Held(*(torch.cat(parts) for parts in zip(*held)))
        return sample(system, times, joined, torch.cat(lambda_min, dim=1), joined_held)

    return buffered_samples


class _SampleBuffer:
    """States at sample times, held until ``size`` instants or ``rows`` run-instants are waiting, then turned into
    samples in one evaluation of the laws: for one run a segment holds ten instants, and one evaluation per segment
    cost more than the solver's steps; a batch's segment has rows enough, and far more rows (100 instants of 256 IBVS
    runs) made each evaluation's temporaries large enough to cost twice as much per row."""

    def __init__(self, system: ClosedLoop, run: RunState, emit: Callable[[Samples], None], size: int = 100,
                 rows: int = 1000, evaluate: Callable | None = None):
        self.system, self.run, self.emit = system, run, emit
        self.size = max(1, min(size, rows // run.active.numel()))
        self.evaluate = evaluate or _buffered_samples(system)
        # (times, states, the stack's lambda_min then, what a sampled-data controller held then) of each add,
        # appended as one entry: a Ctrl-C between two lists' appends had left them of different lengths, and the
        # last flush failed on them
        self.pending: list[tuple[np.ndarray, State, torch.Tensor, Held | None]] = []

    @property
    def count(self) -> int:
        return sum(entry[0].size for entry in self.pending)

    def add(self, times: np.ndarray, states: State, lambda_min: torch.Tensor | None = None) -> None:
        """The states (S, B, ...) at ``times`` (S,), with each run's lambda_min of its stack then (B,; default: the
        stack's now)."""
        if not times.size:
            return
        lambda_min = self.run.stack.lambda_min if lambda_min is None else lambda_min
        self.pending.append((times, states, lambda_min[:, None].expand(-1, times.size), self.run.held))
        if self.count >= self.size:
            self.flush()

    def state_dict(self) -> dict:
        """The instants waiting to be evaluated (a checkpoint's part)."""
        return {"pending": [(torch.from_numpy(times.copy()), tuple(states), lambda_min,
                             None if held is None else tuple(held))
                            for times, states, lambda_min, held in self.pending]}

    def load_state_dict(self, state: dict) -> None:
        self.pending = [(times.numpy(), State(*states), lambda_min, None if held is None else Held(*held))
                        for times, states, lambda_min, held in state["pending"]]

    def flush(self) -> None:
        """Evaluate the waiting instants and emit them; interrupted while evaluating, they stay waiting."""
        if not self.pending:
            return
        times, states, lambda_min, held = zip(*self.pending)
        x = states[0].x
        extra = {} if held[0] is None else {"held": list(held)}  # a sampled-data controller's held values
        chunk = self.evaluate(torch.as_tensor(np.concatenate(times), dtype=x.dtype, device=x.device), list(states),
                              list(lambda_min), **extra)
        self.pending = []
        self.emit(chunk)


# A window's outputs (every time's light parts, every segment end's whole state) stay under this many numbers
# (512 MiB in float64) and this many segments: a 1024-run WMR batch's window then holds 242 segments, a 256-run
# IBVS batch's 110. With runs that settle their own ends, fewer, longer windows are fewer waits for the slowest run:
# the default spread batch took 8.60 s against 10.22 s with half the numbers, and 10.99 s with half of them and at
# most 64 segments, for 59 MiB more peak RSS; a 256-run IBVS Monte Carlo, as fast either way, 130 to 180 MiB more
# (benchmarks/window_size.py; docs/simulation.md, "Windows of segments")
_WINDOW_NUMBERS = 2 ** 26
_WINDOW_SEGMENTS = 256
# A run alone's windows: longer ones save little more (their segment ends are one evaluation a window either way)
# and an interruption ends the run at its window's start, so a Ctrl-C loses at most 3.2 s of the paper runs' time
_ALONE_WINDOW_SEGMENTS = 32
# Whether a batch's runs settle their own segment ends in a window (_Simulation.own_ends); tests turn it off to
# compare with the loop that settles every run at each end together
_OWN_ENDS = True
# An interrupted run goes on from a window start captured at most this long (wall time) before: capturing at every
# segment cost a run alone 9 % of its time
_CAPTURE_EVERY_S = 0.5


def _window_cap(numbers_per_segment: float, change_rate: float) -> int:
    """The most segments in a window: about one stack change in four windows at the running rate of changes per
    segment, within the memory and segment caps; at least one. (A long calm run's rate decays towards 0: after
    6750 segments 0.25 / rate overflowed to inf.)"""
    by_changes = 0.25 / max(change_rate, 1e-6)
    return max(1, min(_WINDOW_SEGMENTS, int(_WINDOW_NUMBERS / numbers_per_segment), int(by_changes)))


@dataclass
class _Window:
    """Consecutive segments that the per-run solver integrates in one call; their requests one after the other."""

    segments: list[_Segment]
    times: list[float]
    starts: list[int]  # where each segment's request starts in ``times``, then len(times)

    @classmethod
    def of(cls, segments: list[_Segment]) -> _Window:
        times, starts = [], [0]
        for segment in segments:
            times += segment.request
            starts.append(len(times))
        return cls(segments, times, starts)

    def from_segment(self, first: int) -> tuple[list[float], list[int]]:
        """The times of the segments from ``first`` on, and the positions of their ends (b ends each request)."""
        offset = self.starts[first]
        return self.times[offset:], [start - 1 - offset for start in self.starts[first + 1:]]

    def tables(self, device: torch.device) -> _WindowTables:
        """Each segment's checked and stencil times as rows of tensors, for the segment ends that runs reach one by
        one (:meth:`_Simulation.settle_runs`)."""
        width = max(len(segment.checked) for segment in self.segments)
        checked, checked_times, stencil, record_at = [], [], [], []
        stencil_size = max((len(s.stencil_index) for s in self.segments if s.stencil_index is not None), default=0)
        for start, segment in zip(self.starts, self.segments):
            pad = width - len(segment.checked)  # the last time again: a repeated check changes no answer
            positions = (segment.checked_index + start).tolist()
            checked.append(positions + positions[-1:] * pad)
            checked_times.append(segment.checked.tolist() + segment.checked[-1:].tolist() * pad)
            recording = segment.stencil_index is not None
            stencil.append((segment.stencil_index + start).tolist() if recording else [0] * stencil_size)
            record_at.append(segment.record_at if recording else math.nan)
        long = dict(dtype=torch.long, device=device)
        return _WindowTables(torch.tensor(checked, **long), torch.tensor(checked_times, dtype=torch.float64),
                             torch.tensor(stencil, **long), torch.tensor(record_at, dtype=torch.float64),
                             torch.tensor([s.stencil_index is not None for s in self.segments], device=device))


class _WindowTables(NamedTuple):
    checked: torch.Tensor  # (E, S): positions in the window's times of each segment's checked times (padded)
    checked_times: torch.Tensor  # (E, S) float64: those times
    stencil: torch.Tensor  # (E, K): positions of each recording's stencil times (rows of zeros where none)
    record_at: torch.Tensor  # (E,) float64: each segment's recording time (NaN where none)
    recording: torch.Tensor  # (E,) bool


class _EndsAhead:
    """The work at the ends of a window's segments (:func:`_segment_end`: the divergence check of the checked times,
    the stack's candidate and, for a full stack, the slot it would replace) for every segment from one on and every
    run, as one evaluation of all their (segment, run) rows: a run alone's long window costs about one segment's end
    instead of one per segment. The candidates' times are a vector of the rows' recording times, as for runs that
    settle their own ends (:meth:`_Simulation.settle_runs`), so they may differ from a segment's own in the last bit.
    It holds until a segment's end changes what the later ones read (a stack that took its point, runs frozen:
    :meth:`stale`); the next segment asked for is then evaluated again, with those after it."""

    def __init__(self, simulation: _Simulation, window: _Window, light: State, ends: State):
        self.simulation, self.window, self.light, self.ends = simulation, window, light, ends
        self.tables = window.tables(simulation.state.x.device)
        self.first: int | None = None  # the first segment of the evaluation held; None: none held

    def stale(self) -> None:
        self.first = None

    def end(self, j: int) -> _SegmentEnd:
        """Segment j's :class:`_SegmentEnd`, as :func:`_segment_end` gives it."""
        if self.first is None:
            self._evaluate(j)
        sim, segment, batch = self.simulation, self.window.segments[j], len(self.simulation.run.active)
        rows, size = slice((j - self.first) * batch, (j - self.first + 1) * batch), len(segment.checked)
        checked = State(*(None if part is None else part[:size, rows] for part in self.checked))
        sampled = checked if segment.samples == size else _at(checked, slice(0, segment.samples))
        bad = newly = None  # read only where some run diverged
        if self.any_bad:
            bad = self.bad[rows, :size]
            newly = bad.any(dim=1) & sim.run.active
        candidate = None
        if segment.stencil_index is not None:
            at = slice(self.candidate_rows[j - self.first], self.candidate_rows[j - self.first] + batch)
            swap = None if self.swap is None else (self.swap[0][at], self.swap[1][at])
            candidate = (self.regressor[at], self.target[at], swap)
        return _SegmentEnd(checked, sampled, _at(self.ends, j), bad, newly, self.any_bad and bool(newly.any()),
                           candidate)

    def _evaluate(self, first: int) -> None:
        sim, tables = self.simulation, self.tables
        batch, count = len(sim.run.active), len(self.window.segments) - first
        device = sim.run.active.device
        segments = torch.arange(first, first + count, device=device).repeat_interleave(batch)  # row e B + b
        runs = torch.arange(batch, device=device).repeat(count)
        self.first = first
        self.checked, self.bad = sim.checked_rows(tables, self.light, segments, runs)
        self.any_bad = bool(self.bad.any())
        recording = [segment.stencil_index is not None for segment in self.window.segments[first:]]
        self.candidate_rows = (np.cumsum([0, *recording[:-1]]) * batch).tolist()
        self.regressor = self.target = self.swap = None
        if any(recording):
            rows = tables.recording[segments].nonzero().flatten()
            at, of = segments[rows], runs[rows]
            t = tables.record_at[at].to(sim.state.x)
            self.regressor, self.target = sim.candidates(tables, self.light, at, of, t)
            if sim.run.stack.full:
                self.swap = sim.run.stack.best_swap(self.regressor, of)


class _Resync(Exception):
    """A window whose runs settle their own segment ends must go one segment at a time instead (a stall, or no run
    left): the exact semantics of the synchronous loop there."""


def _gathered(states: State, positions: torch.Tensor, runs: torch.Tensor) -> State:
    """The states (T, B, ...) of each run of ``runs`` (R,) at its own time positions (R, S): (S, R, ...), Gamma
    left out. One index_select of rows t B + b per part (advanced indexing by two index tensors took twice as
    long: a 1024-run batch's segment ends gather its states thousands of times)."""
    times, batch = states.x.shape[:2]
    rows = (positions.T * batch + runs[None]).flatten()
    return State(*(None if part is None or name == "Gamma"
                   else part.reshape(times * batch, *part.shape[2:]).index_select(0, rows).view(*positions.T.shape,
                                                                                               *part.shape[2:])
                   for name, part in zip(State._fields, states)))


def _overwrite(target: State, source: State, runs: torch.Tensor, first: int = 0) -> None:
    """target[first:, runs] = source, part by part: ``source`` holds the same times (T', B, ...) or one state
    (B, ...) for all of them."""
    for into, value in zip(target, source):
        if into is not None and value is not None:
            into[first:, runs] = value[:, runs] if value.ndim == into.ndim else value[runs]


class _Simulation:
    """One call of :func:`simulate`: the loop over windows of segments and what it changes (the run's state, the
    divergences, the time reached)."""

    def __init__(self, system: ClosedLoop, limits: Limits, solver: SolverSettings, run: RunState, state: State,
                 buffer: _SampleBuffer, store: SampleStore, segment_end: Callable[..., _SegmentEnd],
                 initial_error: torch.Tensor, progress: Any, divergence: list[dict], t_start: float = 0.0):
        self.system, self.limits, self.run, self.state, self.buffer = system, limits, run, state, buffer
        self.store, self.segment_end, self.initial_error, self.progress = store, segment_end, initial_error, progress
        self.integrator = solver.solver_for(system, run, t_start, state)
        self.per_run = isinstance(self.integrator, PerRunSolver)
        # whether a stall may leave runs to integrate again from the window's start (a run alone's stall ends it)
        self.rewinds = self.per_run and len(run.active) > 1
        self.divergence = divergence
        self.status, self.message, self.t_reached = "ok", "", t_start
        self.took = False  # whether a stack changed at the end of the segment settled last
        # segments sampled already by a window whose runs settled their own ends, then taken again one at a time
        self.emitted_ahead = 0
        self.window = {"size": 1, "change_rate": 1.0, "numbers_per_segment": None}
        self.wall_before = 0.0  # wall time of the run before a resumed one
        self.on_checkpoint: Callable[[Checkpoint], None] | None = None
        self.checkpoint_every: float | None = None
        self.next_checkpoint = math.inf
        self.last_checkpoint: Checkpoint | None = None  # a recent window start, while checkpoints are asked for
        self.captured_at = -math.inf
        self.started = time.perf_counter()

    def resume(self, checkpoint: Checkpoint) -> None:
        """Go on from ``checkpoint``: the solver, the counters and the windows as they were (the rest, the state,
        stack, samples and divergences, the caller gave)."""
        self.integrator.restore(checkpoint.solver)
        self.run.nfe = int(checkpoint.nfe)  # the solver's start evaluated the right-hand side: not this run's work
        self.window = dict(checkpoint.window)
        self.wall_before = float(checkpoint.wall_time_s)
        torch.set_rng_state(checkpoint.rng)

    def checkpoints(self, every: float | None, on_checkpoint: Callable[[Checkpoint], None]) -> None:
        """Capture a checkpoint at a window's start every ``_CAPTURE_EVERY_S`` of wall time, kept for an
        interruption, and hand one to ``on_checkpoint`` every ``every`` simulated seconds (None: never)."""
        self.on_checkpoint, self.checkpoint_every = on_checkpoint, every
        self.next_checkpoint = math.inf if every is None else self.t_reached + every

    def capture(self, solver: dict) -> Checkpoint:
        return Checkpoint(t=self.t_reached, state=tuple(self.state), stack=self.run.stack.state_dict(),
                          active=self.run.active.clone(), nfe=self.run.nfe, solver=solver,
                          divergence=[dict(event) for event in self.divergence], store=self.store.state_dict(),
                          buffer=self.buffer.state_dict(), initial_error=self.initial_error,
                          window=dict(self.window), wall_time_s=self.wall_before + time.perf_counter() - self.started,
                          rng=torch.get_rng_state(), held=None if self.run.held is None else tuple(self.run.held))

    def freeze(self, newly: torch.Tensor, when: Callable[[int], float], why: Callable[[int], list[str]]) -> bool:
        """Freeze the runs ``newly`` (B,) and record why; False when no run would be left (then none is frozen)."""
        for index in torch.nonzero(newly).flatten().tolist():
            self.divergence.append({"run": index, "time": when(index), "quantities": why(index)})
        if not (self.run.active & ~newly).any():
            return False
        self.run.active &= ~newly
        return True

    def run_through(self, segments: Iterator[_Segment]) -> None:
        """Window after window: integrate, then settle each segment (check, freeze, record, sample).

        Windows serve batches, whose runs would otherwise wait at every segment's end for the slowest, and a run
        alone, whose segment ends then cost one evaluation a window (:class:`_EndsAhead`); the shared-step solvers
        and a sampled-data controller take one segment at a time. Where a batch's runs settle their own ends inside
        the window (:attr:`own_ends`, :meth:`integrate_settling`), a window is as long as memory allows
        (``_WINDOW_NUMBERS``, ``_WINDOW_SEGMENTS``), and one that meets a stall or would leave no run is taken
        again one segment at a time. Otherwise (the stacks filling, a run alone) every run is settled at each end
        together: a stack that changes mid-window restarts its runs there, and their later steps in the window are
        taken again (a run alone's: the rest of the window is left to the next windows); so a window is one segment
        after a change and doubles after a window without one, up to about one change in four windows (a running
        average of the segments with a change) and to the same memory. A run alone that stalls in a window takes it
        again one segment at a time, so it ends where it would have."""
        window_state = self.window
        again: list[_Segment] = []  # a window's segments to go through one at a time (:class:`_Resync`)
        while True:
            synchronous = bool(again)  # a window taken again one segment at a time: every run at each end together
            batch = [again.pop(0)] if again else self.next_window(segments, window_state["size"])
            if not batch:
                return
            window = _Window.of(batch)
            # the window's start: the per-run solver goes back there after a stall; a checkpoint saves it
            snapshot = (self.integrator.snapshot() if self.rewinds or self.on_checkpoint is not None or len(batch) > 1
                        else None)
            if self.on_checkpoint is not None:
                due = self.t_reached >= self.next_checkpoint - 1e-9
                if due or time.perf_counter() - self.captured_at >= _CAPTURE_EVERY_S:
                    self.last_checkpoint, self.captured_at = self.capture(snapshot), time.perf_counter()
                if due:
                    self.on_checkpoint(self.last_checkpoint)
                    self.next_checkpoint += self.checkpoint_every * max(
                        1, math.ceil((self.t_reached - self.next_checkpoint) / self.checkpoint_every + 1e-9))
            if self.own_ends and not synchronous:
                settled = self.integrate_settling(window, snapshot)
                if settled is None:  # a stall, or no run left: this window one segment at a time
                    again = batch
                    continue
                # no run waits for another's stack: the window as long as memory allows
                window_state["size"] = self.window_cap(window_state, *settled, len(batch), 0.0)
                continue
            try:
                light, ends, steps = self.integrate(window, snapshot=snapshot)
            except _Resync:  # a run alone stalled: this window one segment at a time, to the segment it stalled in
                again = batch
                continue
            ahead = _EndsAhead(self, window, light, ends) if len(batch) > 1 and self.run.held is None else None
            changed = []
            alone = len(self.run.active) == 1
            for j in range(len(batch)):
                if not self.settle(window, j, light, ends, steps, ahead, integrate_on=not alone):
                    return
                changed.append(self.took)
                window_state["change_rate"] = 0.9 * window_state["change_rate"] + 0.1 * self.took
                if self.took and alone:  # it restarted at this end: the rest of the window is the next windows'
                    segments = itertools.chain(batch[j + 1:], segments)
                    break
            if not self.per_run or self.system.sample_period is not None:
                continue  # a sampled-data run restarts every segment
            cap = self.window_cap(window_state, light, ends, len(batch), window_state["change_rate"])
            if alone:
                cap = min(cap, _ALONE_WINDOW_SEGMENTS)
            window_state["size"] = 1 if any(changed) else min(2 * window_state["size"], cap)

    def next_window(self, segments: Iterator[_Segment], size: int) -> list[_Segment]:
        """The next ``size`` segments, fewer where one ends at the next checkpoint's time: a checkpoint is taken at
        a window's start, and ``output.checkpoint_every`` must not wait for a long window."""
        window = []
        for segment in itertools.islice(segments, size):
            window.append(segment)
            if segment.b >= self.next_checkpoint - 1e-9:
                break
        return window

    @staticmethod
    def window_cap(window_state: dict, light: State, ends: State, segments: int, change_rate: float) -> int:
        """:func:`_window_cap` at ``change_rate``, with the numbers a segment takes read off the first window's
        outputs (light numbers of every time, a whole state per segment) and kept in ``window_state``."""
        if window_state["numbers_per_segment"] is None:
            window_state["numbers_per_segment"] = (sum(part.numel() for part in light if part is not None)
                                                   + sum(part.numel() for part in ends)) / segments
        return _window_cap(window_state["numbers_per_segment"], change_rate)

    @property
    def own_ends(self) -> bool:
        """Whether the runs of the batch settle their own segment ends as they reach them (:meth:`settle_runs`):
        the per-run solver, more than one run, full stacks (a filling stack appends for every run at once) and no
        sampled-data controller (whose instants restart every run)."""
        return (_OWN_ENDS and self.per_run and len(self.run.active) > 1 and self.system.sample_period is None
                and self.run.stack.full)

    def integrate_settling(self, window: _Window, snapshot: dict | None) -> tuple[State, State] | None:
        """The window integrated with each run settling its own segment ends as it reaches them: divergence
        checked, frozen, its stack offered the point, restarted where the stack took it (:meth:`settle_runs`), so
        that a run whose stack changes does not hold the others at every recording, nor they it. A segment is
        sampled as soon as every run has settled its end (:meth:`sampled`): the progress and the callbacks follow
        the slowest run, and an interruption keeps every segment sampled. Returns (the light parts at every time,
        every part at the segments' ends); None where the window must go one segment at a time instead (a stall,
        or no run left), everything as at its start but the segments sampled already, which
        :attr:`emitted_ahead` counts."""
        stack, active, divergence = self.run.stack.state_dict(), self.run.active.clone(), len(self.divergence)
        start_state, start_t = self.state, self.t_reached
        tables = window.tables(self.state.x.device)
        count = len(window.segments)
        lambda_min = self.run.stack.lambda_min[None].repeat(count, 1)
        events: list[tuple[int, dict]] = []
        times, ends = window.from_segment(0)
        settled = torch.where(self.run.active, 0, count)  # the ends each run has settled (a frozen run: all)
        sampled = 0

        def sample_settled(light: State, at_ends: State, upto: int) -> None:
            nonlocal sampled
            for j in range(sampled, upto):
                self.divergence.extend(event for segment, event in sorted(events, key=lambda e: e[1]["run"])
                                       if segment == j)
                self.sampled(window, j, light, at_ends, lambda_min)
            sampled = max(sampled, upto)

        def at_end(runs: torch.Tensor, j: torch.Tensor, light: tuple, at_ends: tuple) -> tuple[torch.Tensor, ...]:
            light, at_ends = State(*light), State(*at_ends)
            sample_settled(light, at_ends, int(settled.min()))  # every earlier call's changes are in the outputs
            took, newly = self.settle_runs(tables, lambda_min, events, runs, j, light)
            settled[runs] = torch.where(newly, count, j + 1)
            return took, newly

        try:
            light, at_ends, _ = self.integrator.advance_through(times, ends, None, at_end, tuple(self.state))
        except (SolverStalled, _Resync, KeyboardInterrupt) as stop:
            if isinstance(stop, KeyboardInterrupt) and sampled:  # the run ends at the last segment sampled
                raise
            self.integrator.restore(snapshot)
            self.run.stack.load_state_dict(stack)
            self.run.active.copy_(active)
            del self.divergence[divergence:]
            self.state, self.t_reached, self.emitted_ahead = start_state, start_t, sampled
            if isinstance(stop, KeyboardInterrupt):
                raise
            return None
        light, at_ends = State(*light), State(*at_ends)
        sample_settled(light, at_ends, count)
        return light, at_ends

    def settle_runs(self, tables: _WindowTables, lambda_min: torch.Tensor, events: list, runs: torch.Tensor,
                    j: torch.Tensor, light: State) -> tuple[torch.Tensor, torch.Tensor]:
        """The ends of segments ``j`` (R,) of the window reached by the runs ``runs`` (R,), each its own: check the
        segment's times for divergence and freeze the runs that diverged in it, keep each run's lambda_min for the
        segment's samples, and offer the stack the others' points. Returns (the runs whose stack took the point,
        the runs frozen), (R,) masks, for the stepper. What the synchronous loop does at a segment's end, for any
        mix of runs and segments."""
        _, bad = self.checked_rows(tables, light, j, runs)
        newly = bad.any(dim=1)
        if bool(newly.any()):
            frozen = runs[newly]  # all of them integrated still
            if int(self.run.active.sum()) == len(frozen):
                raise _Resync  # the synchronous loop stops at the first of them: its samples up to there
            _, reasons = self.limits.check(state_samples(self.system, _gathered(light, tables.checked[j[newly]],
                                                                                frozen)),
                                           self.initial_error[frozen])
            first = bad[newly].float().argmax(dim=1)
            when = tables.checked_times[j[newly].cpu(), first.cpu()].tolist()
            for index, segment, t, why in zip(frozen.tolist(), j[newly].tolist(), when, reasons):
                events.append((segment, {"run": index, "time": t, "quantities": why}))
            self.run.active[frozen] = False
            # a frozen run settles no later end: its stack as it is now in the rest of the window's samples
            later = torch.arange(len(lambda_min), device=j.device)[:, None] >= j[newly][None]
            lambda_min[:, frozen] = torch.where(later, self.run.stack.lambda_min[frozen][None], lambda_min[:, frozen])
        # the samples of segment j carry the stack as it is before the offer at its end
        lambda_min[j, runs] = self.run.stack.lambda_min[runs]
        offered = ~newly & tables.recording[j]
        took = torch.zeros_like(newly)
        if bool(offered.any()):
            rows, at = runs[offered], j[offered]
            same = bool((at == at[0]).all())
            t = tables.record_at[at].to(self.state.x)
            t = t[0] if same else t  # one time for all, as the synchronous loop gives it
            regressor, target = self.candidates(tables, light, at, rows, t)
            took[offered] = self.run.stack.offer_rows(rows, regressor, target, t)
        return took, newly

    def checked_rows(self, tables: _WindowTables, light: State, j: torch.Tensor,
                     runs: torch.Tensor) -> tuple[State, torch.Tensor]:
        """The runs ``runs`` (R,) at the checked times of their segments ``j`` (R,) of the window: their states
        there (S, R, ...), Gamma left out, and the divergence found there (R, S)."""
        checked = _gathered(light, tables.checked[j], runs)
        return checked, self.limits.exceeded(state_samples(self.system, checked), self.initial_error[runs])

    def candidates(self, tables: _WindowTables, light: State, j: torch.Tensor, runs: torch.Tensor,
                   t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The points the runs ``runs`` (R,) offer their stacks at the recording times ``t`` (one, or (R,)) of their
        segments ``j`` (R,) of the window: (calY (R, n, p), xdot - drift (R, n)). A run may appear once per segment
        (:class:`_EndsAhead`); ``runs`` as long as the batch is then every run once, in order."""
        every = len(runs) == len(self.run.active)  # no per-run gathering
        with contextlib.nullcontext() if every else self.system.for_runs(runs):
            return self.system.candidate(t, _gathered(light, tables.stencil[j], runs))

    def sampled(self, window: _Window, j: int, light: State, ends: State, lambda_min: torch.Tensor) -> None:
        """The window's segment j, settled already by every run: its samples, the state and the time at its end."""
        segment, start = window.segments[j], window.starts[j]
        checked = _instants(_at(light, slice(start, window.starts[j + 1])), segment.checked_index)
        self.buffer.add(segment.checked[:segment.samples], _at(checked, slice(0, segment.samples)), lambda_min[j])
        self.state, self.t_reached = _at(ends, j), segment.b
        if self.progress is not None:
            self.progress.update(segment.b - segment.a)

    def integrate(self, window: _Window, first: int = 0, runs: torch.Tensor | None = None,
                  snapshot: dict | None = None) -> tuple[State, State, torch.Tensor | None]:
        """The solution on the window's segments from ``first`` on (the runs ``runs``, all: None), from the time
        reached: (its states at every time (T, B, ...), Gamma left out by the per-run solver; the states at the
        segments' ends (E, B, ...); the per-run solver's steps there (E, B, 3), else None). Runs the solver stalls
        on diverge there; the others are integrated again from the same start (``snapshot``, the solver's state
        there, where the caller took one), the per-run ones exactly as before."""
        times, ends = window.from_segment(first)
        while True:
            if snapshot is None and self.rewinds:
                snapshot = self.integrator.snapshot()
            try:
                if self.per_run:
                    light, at_ends, steps = self.integrator.advance_through(times, ends, runs)
                    return State(*light), State(*at_ends), steps
                solution = State(*self.integrator.advance(times))
                return solution, _at(solution, torch.tensor(ends)), None
            except SolverStalled as stall:
                if not self.rewinds and len(window.segments) - first > 1 and snapshot is not None:
                    self.integrator.restore(snapshot)  # a run alone: where it stalls, one segment at a time
                    raise _Resync from None
                stalled = torch.zeros_like(self.run.active)
                stalled[stall.runs if stall.runs is not None else self.run.active.nonzero().flatten()] = True
                stalled &= self.run.active if runs is None else self.run.active & runs
                why, t = [f"solver stalled ({stall})"], self.t_reached
                if not self.freeze(stalled, lambda _: t, lambda _: why):
                    self.status, self.message = "diverged", f"the solver stalled after t = {t:.6g} s ({stall})"
                    raise _NothingLeft from None
                if self.per_run:  # back to the start: the others take exactly the steps they took
                    self.integrator.restore(snapshot)
                    self.integrator.hold(stalled, self.state)
                else:
                    self.integrator.restart(t, self.state)

    def settle(self, window: _Window, j: int, light: State, ends: State, steps: torch.Tensor | None,
               ahead: _EndsAhead | None = None, integrate_on: bool = True) -> bool:
        """The end of the window's segment j: freeze the runs that diverged in it, sample it, offer the stack its
        point. False when no run is left. ``ahead`` holds the segment-end work of the window's segments where it
        was done for all of them at once; ``integrate_on``: runs whose stack took the point are integrated again to
        the window's end (else the caller leaves the rest of the window to the next ones)."""
        segment, start = window.segments[j], window.starts[j]
        self.took = False
        emitted = self.emitted_ahead > 0  # its samples and progress are out already
        self.emitted_ahead -= emitted
        t_record = torch.tensor(segment.record_at or segment.b, dtype=self.state.x.dtype, device=self.state.x.device)

        def end_of_segment() -> _SegmentEnd:
            return self.segment_end(_at(light, slice(start, window.starts[j + 1])), _at(ends, j),
                                    segment.checked_index, segment.samples, segment.stencil_index, t_record,
                                    self.initial_error, self.run.stack.full)

        end = end_of_segment() if ahead is None else ahead.end(j)
        while end.any_newly:
            if ahead is not None:
                ahead.stale()  # the runs frozen hold their state in the later segments' outputs
            newly = end.newly
            _, reasons = self.limits.check(state_samples(self.system, end.checked), self.initial_error)
            first = end.bad.float().argmax(dim=1)
            if not self.freeze(newly, lambda index: float(segment.checked[first[index]]), reasons.__getitem__):
                stop = int(first[newly].min())  # no run left: the samples before the first bad one, and stop
                if not emitted:
                    self.buffer.add(segment.checked[:stop], _at(end.checked, slice(0, stop)))
                self.status = "diverged"
                return False
            if self.per_run:  # the others' steps never saw them: they hold their state from the segment's start
                self.integrator.hold(newly, self.state)
                _overwrite(light, self.state, newly, start)
                _overwrite(ends, self.state, newly, j)
            else:  # the shared step saw the frozen runs: the segment again (a window is one segment)
                self.integrator.restart(self.t_reached, self.state)
                again, again_ends, _ = self.integrate(window, j)
                every = torch.ones_like(newly)
                _overwrite(light, again, every, start)
                _overwrite(ends, again_ends, every, j)
            end = end_of_segment()
        if not emitted:
            self.buffer.add(segment.checked[:segment.samples], end.sampled)
        self.state, self.t_reached = end.final, segment.b
        if end.candidate is not None:
            took = self.run.stack.offer(*end.candidate[:2], segment.record_at, end.candidate[2], self.run.active)
            if took.any():
                if ahead is not None:
                    ahead.stale()
                # their right-hand side changed at b; their steps beyond it saw the old stack and are taken again
                if steps is None:
                    self.integrator.restart(segment.b, self.state, took)
                else:
                    self.integrator.restart(segment.b, self.state, took, steps[j])
                self.took = True
                if integrate_on and j + 1 < len(window.segments):
                    again, again_ends, again_steps = self.integrate(window, j + 1, took)
                    _overwrite(light, again, took, window.starts[j + 1])
                    _overwrite(ends, again_ends, took, j + 1)
                    steps[j + 1:, took] = again_steps[:, took]
        if segment.hold:  # a sampling instant: the controller measures and applies anew, and every run restarts
            self.run.held = self.system.hold(torch.tensor(segment.b, dtype=self.state.x.dtype,
                                                          device=self.state.x.device), self.state)
            if steps is None:
                self.integrator.restart(segment.b, self.state)
            else:
                self.integrator.restart(segment.b, self.state, None, steps[j])
        if self.progress is not None and not emitted:
            self.progress.update(segment.b - segment.a)
        return True


def simulate(system: ClosedLoop, x0: torch.Tensor, t_final: float, dt_sample: float,
             solver: SolverSettings | None = None, callbacks: list[Callback] = (), progress: Any = None,
             limits: Limits | None = None, max_samples: int | None = None, *, resume: Checkpoint | None = None,
             on_checkpoint: Callable[[Checkpoint], None] | None = None,
             checkpoint_every: float | None = None) -> SimulationResult:
    """Integrate the closed loop from x0 (B, n) over [0, t_final], sampling every ``dt_sample`` seconds.

    Args:
        callbacks: called with the samples as soon as they exist (live TensorBoard, progress), about every 100
            samples.
        progress: a tqdm-like object with ``update(seconds)``, or None.
        limits: the bounds whose crossing (or a non-finite value) makes a run diverge, checked at every sample time.
        max_samples: the most samples kept for the result (see :class:`SampleStore`); None keeps every one.
        resume: a :class:`~aac_torch.checkpoint.Checkpoint` of this system and x0 to go on from, instead of t = 0;
            the result is that of the run never stopped (its samples from t = 0 included).
        on_checkpoint: called with a checkpoint every ``checkpoint_every`` simulated seconds (None: never). With
            it, an interrupted run's result carries the latest checkpoint (``SimulationResult.checkpoint``), and
            a run that reached ``t_final`` one at its end, which a resume goes on from without a step.

    The loop, segment by segment between the history stack's recording times: advance the solver to the segment's
    times, check them for divergence, freeze the runs that diverged (each run's own steps never saw them; the shared
    step integrates the segment again without them), record the stack's candidate, sample. The per-run solver
    advances a batch through several segments at once, each run settling its own segment ends as it reaches them
    once the stacks are full (:class:`_Simulation`; docs/simulation.md, "Windows of segments"). When no run is left
    the integration stops. A run the solver stalls on diverges too. Ctrl-C (or SIGTERM turned into it) at any point
    ends the run as "interrupted" with what it has. Returns the samples at the ``dt_sample`` grid (decimated beyond
    ``max_samples``), up to the stop.

    The integration runs under ``torch.inference_mode()`` (nothing in it differentiates): each of a paper run's
    thousands of small tensor operations then skips autograd's dispatch and version counting, about a fifth of an
    eager run's time. The result's samples and final state are ordinary tensors (the samples joined outside
    inference mode, the final state copied out of it), so a caller may change them in place.
    """
    with torch.inference_mode():
        result = _simulate(system, x0, t_final, dt_sample, solver, callbacks, progress, limits, max_samples,
                           resume, on_checkpoint, checkpoint_every)
    result.final_state = State(*(_ordinary(part) for part in result.final_state))
    return result


def _ordinary(value: torch.Tensor) -> torch.Tensor:
    """``value``, or a copy of it outside inference mode where it is an inference tensor (which cannot be changed
    in place there, nor saved for backward)."""
    return value.clone() if value.is_inference() else value


def _seconds(value: object) -> bool:
    """Whether ``value`` is a positive real number of seconds (not a bool, a string or a tensor)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and value > 0


def _simulate(system: ClosedLoop, x0: torch.Tensor, t_final: float, dt_sample: float, solver: SolverSettings | None,
              callbacks: list[Callback], progress: Any, limits: Limits | None, max_samples: int | None,
              resume: Checkpoint | None, on_checkpoint: Callable[[Checkpoint], None] | None,
              checkpoint_every: float | None) -> SimulationResult:
    """:func:`simulate`'s work, under inference mode."""
    solver = SolverSettings() if solver is None else solver
    limits = Limits() if limits is None else limits
    for name, value, kind in [("solver", solver, SolverSettings), ("limits", limits, Limits)]:
        if not isinstance(value, kind):
            raise ConfigError(name, f"a {kind.__name__} (aac.{kind.__name__}(...)) or None", value)
    if progress is not None and not callable(getattr(progress, "update", None)):
        raise ConfigError("progress", "a tqdm-like object with update(seconds), or None (aac.run takes true)", progress)
    if not (_seconds(t_final) and t_final < math.inf):
        raise ConfigError("t_final", "a positive, finite horizon in seconds", t_final)
    if not (_seconds(dt_sample) and dt_sample <= t_final):
        raise ConfigError("dt_sample", f"a sampling interval in (0, t_final = {t_final}]", dt_sample)
    if not on_grid(t_final, dt_sample):  # the samples would stop short of t_final, and the final state with them
        raise ConfigError("dt_sample", f"a sampling interval that divides t_final = {t_final:g} s", dt_sample)
    check_finest(t_final, dt_sample)
    if checkpoint_every is not None and not _seconds(checkpoint_every):
        raise ConfigError("checkpoint_every", "a positive interval in simulated seconds, or null", checkpoint_every)
    system.check_initial_states(x0)
    offsets = np.asarray(system.estimator.sample_offsets())
    t_end = round(float(t_final), _TIME_DECIMALS)
    store = SampleStore(max_samples, expected=round(t_end / float(dt_sample)) + 1)
    run = RunState.start(system, x0.shape[0], x0.device)
    state = system.initial_state(x0)
    divergence: list[dict] = []
    loop, interrupted = None, False

    def emit(chunk: Samples) -> None:
        if chunk["t"].numel():
            store.append(chunk)
            for callback in callbacks:
                callback(chunk)

    # the work of every segment besides the solver's steps, and the samples' evaluation, compiled like the steps with
    # solver.compile
    maybe_compiled = compiled if solver.compile else lambda function: function
    segment_end = maybe_compiled(_segment_end(system, limits, run))
    buffer = _SampleBuffer(system, run, emit, evaluate=maybe_compiled(_buffered_samples(system)))
    started = time.perf_counter()
    try:
        if resume is None:
            t0 = torch.zeros(1, dtype=x0.dtype, device=x0.device)
            if system.sample_period is not None:  # the first sampling instant
                run.held = system.hold(t0[0], state)
            initial = sample(system, t0, stacked([state]), run.stack.lambda_min[:, None],
                             None if run.held is None else Held(*(part[None] for part in run.held)))
            emit(initial)
            initial_error = initial["xbar"][:, 0].norm(dim=-1)
            bad, reasons = limits.check(initial, initial_error)
            for index in torch.nonzero(bad[:, 0]).flatten().tolist():  # out of bounds from the start: frozen at 0
                divergence.append({"run": index, "time": 0.0, "quantities": reasons[index]})
            run.active &= ~bad[:, 0]
            t_start = 0.0
        else:
            state, initial_error, t_start = _resumed(resume, state, run, store, buffer, divergence, t_end,
                                                     dt_sample)
        if not run.active.any():
            raise _NothingLeft
        loop = _Simulation(system, limits, solver, run, state, buffer, store, segment_end, initial_error, progress,
                           divergence, t_start)
        if resume is not None:
            loop.resume(resume)
            if progress is not None:
                progress.update(t_start)
        if on_checkpoint is not None:
            loop.checkpoints(checkpoint_every, on_checkpoint)
        loop.run_through(_segments(t_end, system.estimator.dt_stack, dt_sample, offsets, t_start,
                                   system.sample_period))
    except _NothingLeft:
        pass
    except KeyboardInterrupt:
        interrupted = True
    buffer.flush()
    checkpoint = None
    if loop is not None and on_checkpoint is not None:
        if interrupted:
            checkpoint = loop.last_checkpoint
        elif loop.t_reached == t_end and loop.status == "ok":  # its end, every sample in the store
            checkpoint = loop.capture(loop.integrator.snapshot())
    state, t_reached = (state, 0.0) if loop is None else (loop.state, loop.t_reached)
    status, message = ("ok", "") if loop is None else (loop.status, loop.message)
    if interrupted:
        status, message = "interrupted", f"interrupted after t = {t_reached:.6g} s"
    run_status = [status if status == "interrupted" else "ok"] * x0.shape[0]
    for event in divergence:
        run_status[event["run"]] = "diverged"
    if divergence:
        status = "diverged" if status != "interrupted" else status
        message = message or divergence_message(divergence)
    steps = None if loop is None else getattr(loop.integrator, "accepted", None)
    wall = time.perf_counter() - started + (0.0 if resume is None else float(resume.wall_time_s))
    with torch.inference_mode(False):  # the samples joined into ordinary tensors: no copy of them afterwards
        samples = store.samples()
        if samples.get("x") is not None:  # which samples are the runs' own, and which a frozen run's held state
            samples["valid"] = valid_mask(samples["t"], x0.shape[0], divergence, system.estimator.dt_stack)
    return SimulationResult(samples=samples, final_state=state, status=status, t_final=t_reached, nfe=run.nfe,
                            wall_time_s=wall, message=message, run_status=run_status,
                            divergence=divergence, stack=run.stack,
                            accepted_steps=None if steps is None else steps.tolist(),
                            checkpoint=checkpoint)


def _check_samples_of(checkpoint: Checkpoint, x0: torch.Tensor, dt_sample: float) -> None:
    """A ConfigError on ``resume`` unless the checkpoint's samples, kept (its store) and waiting (its buffer), are
    every ``dt_sample`` of runs that started at x0: another dt_sample had mixed two grids in one trajectory, another
    x0 had samples that do not start at it."""
    chunks = [chunk for chunk in checkpoint.store.get("chunks", ()) if chunk["t"].numel()]
    times = [chunk["t"].double() for chunk in chunks]
    index = [chunk["index"].double() for chunk in chunks]
    seen = int(checkpoint.store.get("seen", 0))
    for entry in checkpoint.buffer.get("pending", ()):  # the running indices go on from the samples kept
        pending = torch.as_tensor(entry[0], dtype=torch.float64).reshape(-1)
        times.append(pending)
        index.append(torch.arange(seen, seen + len(pending), dtype=torch.float64))
        seen += len(pending)
    if times and not torch.allclose(torch.cat(times), torch.cat(index) * dt_sample, rtol=1e-9, atol=1e-12):
        raise ConfigError("resume", f"a checkpoint of samples every dt_sample = {dt_sample:g} s",
                          f"samples at {[round(value, 12) for value in torch.cat(times)[:4].tolist()]} s")
    if chunks and int(chunks[0]["index"][0]) == 0 and not torch.equal(chunks[0]["x"][:, 0], x0):
        raise ConfigError("resume", "a checkpoint of runs that started at this x0", chunks[0]["x"][:3, 0])


def _resumed(checkpoint: Checkpoint, state: State, run: RunState, store: SampleStore, buffer: _SampleBuffer,
             divergence: list[dict], t_end: float, dt_sample: float) -> tuple[State, torch.Tensor, float]:
    """Load a checkpoint's run state, samples and divergences into the new simulation's; (its ODE state, the
    initial errors, its time). ``state`` is this experiment's initial state: the checkpoint must be of its shapes,
    its time within the horizon ``t_end`` and its samples of runs from this x0 every ``dt_sample``; a ConfigError on
    ``resume`` otherwise."""
    t = checkpoint.t
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not 0 <= t <= t_end:
        raise ConfigError("resume", f"a checkpoint within this experiment's horizon, a time in [0, {t_end:g}] s", t)
    if not isinstance(checkpoint.state, (tuple, list)) or len(checkpoint.state) != len(State._fields):
        raise ConfigError("resume", f"a checkpoint whose state has the {len(State._fields)} parts of State",
                          type(checkpoint.state).__name__)
    saved = State(*checkpoint.state)
    for name, part, mine in zip(State._fields, saved, state):
        if not isinstance(part, torch.Tensor) or part.shape != mine.shape or part.dtype != mine.dtype:
            raise ConfigError("resume", f"a checkpoint of this experiment: its {name} {described(mine)} (the same "
                              "batch size, basis, plant and dtype)", described(part))
    _check_samples_of(checkpoint, state.x, dt_sample)
    run.stack.load_state_dict(checkpoint.stack)
    run.active.copy_(checkpoint.active)
    run.held = None if checkpoint.held is None else Held(*(part.to(state.x) for part in checkpoint.held))
    store.load_state_dict(checkpoint.store)
    buffer.load_state_dict(checkpoint.buffer)
    divergence.extend(dict(event) for event in checkpoint.divergence)
    return State(*(part.to(mine) for part, mine in zip(saved, state))), checkpoint.initial_error, float(checkpoint.t)
