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
from torchdiffeq import odeint

from aac_torch.closed_loop import ClosedLoop, State
from aac_torch.errors import ConfigError

SOLVERS = ("dopri5", "dopri8", "bosh3", "fehlberg2", "adaptive_heun", "rk4", "midpoint", "euler", "explicit_adams",
           "implicit_adams")
FIXED_STEP_SOLVERS = ("rk4", "midpoint", "euler", "explicit_adams", "implicit_adams")
_TIME_DECIMALS = 12  # times closer than 1e-12 s are one time

Samples = dict[str, torch.Tensor]  # "t": (S,); every other entry (B, S, ...)
Callback = Callable[[Samples], None]


@dataclass
class SolverSettings:
    method: str = "dopri5"
    rtol: float = 1e-7
    atol: float = 1e-9
    options: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.method not in SOLVERS:
            raise ConfigError("solver.method", f"one of {list(SOLVERS)}", self.method)
        for key in ("rtol", "atol"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"solver.{key}", "a positive tolerance", getattr(self, key))
        if self.method in FIXED_STEP_SOLVERS and not (self.options or {}).get("step_size", 0) > 0:
            raise ConfigError("solver.options.step_size", f"a positive step for the fixed-step solver {self.method}",
                              (self.options or {}).get("step_size"))


@dataclass
class SimulationResult:
    samples: Samples
    final_state: State
    status: str  # "ok", "diverged" or "interrupted"
    t_final: float
    nfe: int
    wall_time_s: float
    message: str = ""


def _grid(start: float, stop: float, step: float) -> np.ndarray:
    count = int(math.floor((stop - start) / step + 1e-9))
    return np.round(start + step * np.arange(count + 1), _TIME_DECIMALS)


def sample(system: ClosedLoop, times: torch.Tensor, states: list[State]) -> Samples:
    """The logged signals at sampling times: (B, S, ...) each, and "t" (S,)."""
    rows: dict[str, list[torch.Tensor]] = {}
    for t, state in zip(times, states):
        s = system.signals(t, state)
        values = {"x": state.x, "xbar": s.xbar, "u": s.u, "u_hat": s.u_hat, "Wc": state.Wc, "Wa": state.Wa,
                  "theta_hat": state.theta_hat, "value": s.value, "bellman_error": s.delta, "J": state.J,
                  "lambda_min": system.stack.lambda_min,
                  "theta_true": system.plant.true_parameters(state.x, state.hidden),
                  **system.plant.extra_signals(state.x, state.hidden)}
        for key, value in values.items():
            rows.setdefault(key, []).append(value)
    out = {key: torch.stack(value, dim=1) for key, value in rows.items()}
    out["t"] = times
    return out


def _first_bad_time(samples: Samples) -> int | None:
    finite = torch.ones_like(samples["t"], dtype=torch.bool)
    for key, value in samples.items():
        if key != "t":
            finite &= torch.isfinite(value.reshape(value.shape[0], value.shape[1], -1)).all(dim=-1).all(dim=0)
    bad = torch.nonzero(~finite).flatten()
    return int(bad[0]) if bad.numel() else None


def simulate(system: ClosedLoop, x0: torch.Tensor, t_final: float, dt_sample: float = 0.01,
             solver: SolverSettings | None = None, callbacks: list[Callback] = (), progress: Any = None) -> SimulationResult:
    """Integrate the closed loop from x0 (B, n) over [0, t_final].

    Args:
        callbacks: called with each segment's samples as soon as they exist (live TensorBoard, progress).
        progress: a tqdm-like object with ``update(seconds)``, or None.

    Returns the samples at the ``dt_sample`` grid (run up to the stop where it diverged or was interrupted).
    """
    solver = solver or SolverSettings()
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
    chunks: list[Samples] = []
    status, message, t_reached = "ok", "", 0.0

    def emit(chunk: Samples) -> None:
        if chunk["t"].numel():
            chunks.append(chunk)
            for callback in callbacks:
                callback(chunk)

    started = time.perf_counter()
    try:
        emit(sample(system, as_times([0.0]), [state]))
        for a, b in zip(boundaries[:-1], boundaries[1:]):
            recording = bool(np.isin(b, recording_times))
            record_at = b - offsets.max()  # the stencil ends at b, inside this segment
            stencil_times = np.round(record_at + offsets, _TIME_DECIMALS) if recording else np.empty(0)
            in_segment = sample_times[(sample_times > a) & (sample_times <= b)]
            request = np.unique(np.concatenate([[a, b], in_segment, stencil_times]))
            solution = odeint(system, tuple(state), as_times(request), method=solver.method, rtol=solver.rtol,
                              atol=solver.atol, options=dict(solver.options or {}))
            index = {t: i for i, t in enumerate(request.tolist())}
            states_at = lambda ts: [State(*(part[index[t]] for part in solution)) for t in ts.tolist()]  # noqa: E731
            chunk = sample(system, as_times(in_segment), states_at(in_segment)) if in_segment.size else None
            bad = _first_bad_time(chunk) if chunk is not None else None
            if chunk is not None:
                emit({k: v[:bad] if k == "t" else v[:, :bad] for k, v in chunk.items()})
            (state,) = states_at(np.array([b]))
            if bad is not None or not all(torch.isfinite(part).all() for part in state):
                status, message = "diverged", f"a non-finite value between t = {a:.6g} s and {b:.6g} s"
                break
            t_reached = float(b)
            if recording:
                system.record(float(record_at), states_at(stencil_times))
            if progress is not None:
                progress.update(float(b - a))
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted after t = {t_reached:.6g} s"
    except AssertionError as error:  # torchdiffeq's step-size underflow or max_num_steps: a stiff blow-up
        if not any(text in str(error) for text in ("underflow in dt", "max_num_steps")):
            raise
        status, message = "diverged", f"the solver stalled after t = {t_reached:.6g} s ({error})"
    samples = {key: torch.cat([c[key] for c in chunks], dim=0 if key == "t" else 1) for key in chunks[0]} \
        if chunks else {}
    return SimulationResult(samples=samples, final_state=state, status=status, t_final=t_reached, nfe=system.nfe,
                            wall_time_s=time.perf_counter() - started, message=message)
