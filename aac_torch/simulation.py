"""Integration of the closed loop with torchdiffeq, segment by segment between history-stack recordings.

The stack changes only at recording times t_k = k dt_stack, so the right-hand side is smooth on each segment
[t_(k-1), t_k] and an adaptive solver integrates it without crossing a jump. Each segment asks the solver for the
sampling grid (for outputs) and for the stencil times of the derivative estimate at t_k, all dense output.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np
import torch
from aac_torch.closed_loop import ClosedLoop, State
from aac_torch.divergence import Limits
from aac_torch.errors import ConfigError
from aac_torch.integration import ContinuedSolver, SegmentSolver, is_adaptive
from aac_torch.sample_store import Samples, SampleStore

SOLVERS = ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun", "rk4", "midpoint", "euler", "explicit_adams",
           "implicit_adams")
FIXED_STEP_SOLVERS = ("rk4", "midpoint", "euler", "explicit_adams", "implicit_adams")
_TIME_DECIMALS = 12  # times closer than 1e-12 s are one time

Callback = Callable[[Samples], None]


@dataclass
class SolverSettings:
    method: str = "dopri5"
    rtol: float = 1e-7
    atol: float = 1e-9
    options: Mapping[str, Any] = field(default_factory=dict)
    continued: bool = True  # an adaptive solver is carried across recordings, restarted only where the stack changed

    def __post_init__(self):
        if self.method not in SOLVERS:
            raise ConfigError("solver.method", f"one of {list(SOLVERS)}", self.method)
        for key in ("rtol", "atol"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"solver.{key}", "a positive tolerance", getattr(self, key))
        if self.method in FIXED_STEP_SOLVERS and not (self.options or {}).get("step_size", 0) > 0:
            raise ConfigError("solver.options.step_size", f"a positive step for the fixed-step solver {self.method}",
                              (self.options or {}).get("step_size"))
        if not isinstance(self.continued, bool):
            raise ConfigError("solver.continued", "true or false", self.continued)

    def solver_for(self, system: ClosedLoop, t0: float, state: State) -> ContinuedSolver | SegmentSolver:
        kind = ContinuedSolver if self.continued and is_adaptive(self.method) else SegmentSolver
        return kind(system, t0, tuple(state), self.method, self.rtol, self.atol, dict(self.options or {}))


@dataclass
class SimulationResult:
    samples: Samples
    final_state: State
    status: str  # "ok", "diverged" or "interrupted"
    t_final: float
    nfe: int
    wall_time_s: float
    message: str = ""
    run_status: list[str] = field(default_factory=list)  # per run: "ok", "diverged" or "interrupted"
    divergence: list[dict] = field(default_factory=list)  # per diverged run: run, time, quantities


class _NothingLeft(Exception):
    """Every run of the batch has diverged."""


def _grid(start: float, stop: float, step: float) -> np.ndarray:
    count = int(math.floor((stop - start) / step + 1e-9))
    return np.round(start + step * np.arange(count + 1), _TIME_DECIMALS)


def sample(system: ClosedLoop, times: torch.Tensor, states: list[State]) -> Samples:
    """The logged signals at sampling times: (B, S, ...) each, and "t" (S,).

    One evaluation of the laws for all S times: the states of the B runs are stacked run-major into B * S rows (row
    b * S + s is run b at times[s], the layout of ``DriftFreePlant.theta_rows``), each row with its own time.
    """
    if not states:
        return {"t": times}
    batch, steps = states[0].x.shape[0], len(states)
    rows = State(*(torch.stack(parts, dim=1).reshape(batch * steps, *parts[0].shape[1:]) for parts in zip(*states)))
    s = system.signals(times.repeat(batch), rows)
    values = {"x": rows.x, "xbar": s.xbar, "u": s.u, "u_hat": s.u_hat, "probe": s.u - s.u_hat,  # as applied
              "Wc": rows.Wc, "Wa": rows.Wa, "theta_hat": rows.theta_hat, "value": s.value, "bellman_error": s.delta,
              "J": rows.J, "lambda_min": system.stack.lambda_min.repeat_interleave(steps),  # one stack for all S
              "theta_true": system.plant.true_parameters(rows.x, rows.hidden),
              **system.plant.extra_signals(rows.x, rows.hidden)}
    out = {key: value.reshape(batch, steps, *value.shape[1:]) for key, value in values.items()}
    out["t"] = times
    return out


def simulate(system: ClosedLoop, x0: torch.Tensor, t_final: float, dt_sample: float = 0.01,
             solver: SolverSettings | None = None, callbacks: list[Callback] = (), progress: Any = None,
             limits: Limits | None = None, max_samples: int | None = None) -> SimulationResult:
    """Integrate the closed loop from x0 (B, n) over [0, t_final].

    Args:
        callbacks: called with each segment's samples as soon as they exist (live TensorBoard, progress).
        progress: a tqdm-like object with ``update(seconds)``, or None.
        limits: the bounds whose crossing (or a non-finite value) makes a run diverge.
        max_samples: the most samples kept for the result (see :class:`SampleStore`); None keeps every one.

    A run of a batch that diverges is frozen at the start of the segment in which it did, and the segment is
    integrated again without it, so the other runs finish as if alone; when no run is left the integration stops.
    Returns the samples at the ``dt_sample`` grid (decimated beyond ``max_samples``), up to the stop.
    """
    solver = solver or SolverSettings()
    limits = limits or Limits()
    if not t_final > 0:
        raise ConfigError("t_final", "a positive horizon in seconds", t_final)
    if not 0 < dt_sample <= t_final:
        raise ConfigError("dt_sample", f"a sampling interval in (0, t_final = {t_final}]", dt_sample)
    offsets = np.asarray(system.estimator.sample_offsets())
    t_end = round(float(t_final), _TIME_DECIMALS)
    sample_times = _grid(0.0, t_end, dt_sample)
    recording_times = _grid(0.0, t_end, system.estimator.dt_stack)[1:]
    boundaries = np.union1d(recording_times, [0.0, t_end])
    as_times = lambda values: torch.as_tensor(values, dtype=x0.dtype, device=x0.device)  # noqa: E731

    state = system.initial_state(x0)
    store = SampleStore(max_samples)
    status, message, t_reached = "ok", "", 0.0
    divergence: list[dict] = []

    def emit(chunk: Samples) -> None:
        if chunk["t"].numel():
            store.append(chunk)
            for callback in callbacks:
                callback(chunk)

    started = time.perf_counter()
    try:
        initial = sample(system, as_times([0.0]), [state])
        emit(initial)
        initial_error = initial["xbar"][:, 0].norm(dim=-1)
        bad, reasons = limits.check(initial, initial_error)
        for run in torch.nonzero(bad[:, 0]).flatten().tolist():  # out of bounds from the start: frozen from t = 0
            divergence.append({"run": run, "time": 0.0, "quantities": reasons[run]})
        system.active &= ~bad[:, 0]
        if not system.active.any():
            raise _NothingLeft
        integrator = solver.solver_for(system, 0.0, state)
        for a, b in zip(boundaries[:-1], boundaries[1:]):
            recording = bool(np.isin(b, recording_times))
            record_at = b - offsets.max()  # the stencil ends at b, inside this segment
            stencil_times = np.round(record_at + offsets, _TIME_DECIMALS) if recording else np.empty(0)
            in_segment = sample_times[(sample_times > a) & (sample_times <= b)]
            request = np.unique(np.concatenate([[b], in_segment, stencil_times]))
            while True:  # once, or again after freezing runs that diverged in this segment
                index = {t: i for i, t in enumerate(request.tolist())}
                solution = [State(*y) for y in integrator.advance(request.tolist())]
                states_at = lambda ts: [solution[index[t]] for t in ts]  # noqa: E731
                checked = np.append(in_segment, b) if b not in in_segment else in_segment
                chunk = sample(system, as_times(checked), states_at(checked.tolist()))
                bad, reasons = limits.check(chunk, initial_error)
                newly = bad.any(dim=1) & system.active
                if not newly.any():
                    break
                first = bad.float().argmax(dim=1)
                for run in torch.nonzero(newly).flatten().tolist():
                    divergence.append({"run": run, "time": float(checked[first[run]]), "quantities": reasons[run]})
                if not (system.active & ~newly).any():
                    break
                system.active &= ~newly
                integrator.restart(float(a), state)  # the frozen runs changed the right-hand side
            if newly.any():  # no run left: keep the samples before the first bad one and stop
                stop = int(first[newly].min())
                emit({k: v[:stop] if k == "t" else v[:, :stop] for k, v in chunk.items()})
                status = "diverged"
                break
            emit({k: v[:in_segment.size] if k == "t" else v[:, :in_segment.size] for k, v in chunk.items()})
            (state,) = states_at([b])
            t_reached = float(b)
            if recording and system.record(float(record_at), states_at(stencil_times.tolist())):
                integrator.restart(float(b), state)  # the stack took a point: the right-hand side changed at b
            if progress is not None:
                progress.update(float(b - a))
    except _NothingLeft:
        pass
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted after t = {t_reached:.6g} s"
    except AssertionError as error:  # torchdiffeq's step-size underflow or max_num_steps: a stiff blow-up
        if not any(text in str(error) for text in ("underflow in dt", "max_num_steps")):
            raise
        status, message = "diverged", f"the solver stalled after t = {t_reached:.6g} s ({error})"
        divergence += [{"run": run, "time": t_reached, "quantities": ["solver stalled"]}
                       for run in torch.nonzero(system.active).flatten().tolist()]
    run_status = [status if status == "interrupted" else "ok"] * x0.shape[0]
    for event in divergence:
        run_status[event["run"]] = "diverged"
    if divergence:
        status = "diverged" if status != "interrupted" else status
        message = message or "; ".join(f"run {e['run']} at t = {e['time']:.6g} s: {', '.join(e['quantities'])}"
                                       for e in divergence[:5]) + (" ..." if len(divergence) > 5 else "")
    return SimulationResult(samples=store.samples(), final_state=state, status=status, t_final=t_reached, nfe=system.nfe,
                            wall_time_s=time.perf_counter() - started, message=message, run_status=run_status,
                            divergence=divergence)
