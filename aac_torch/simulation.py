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
    estimator = system.estimator
    offsets = np.asarray(estimator.sample_offsets())
    sample_times = _grid(0.0, t_final, dt_sample)
    boundaries = np.union1d(_grid(0.0, t_final, estimator.dt_stack), [t_final])
    dtype = x0.dtype

    state = system.initial_state(x0)
    chunks: list[Samples] = []
    status, message, t_reached = "ok", "", 0.0
    started = time.perf_counter()
    first = sample(system, torch.zeros(1, dtype=dtype, device=x0.device), [state]) if sample_times[0] == 0.0 else None
    try:
        if first is not None:
            chunks.append(first)
            for callback in callbacks:
                callback(first)
        for a, b in zip(boundaries[:-1], boundaries[1:]):
            is_recording = b <= t_final and np.isclose(b / estimator.dt_stack, round(b / estimator.dt_stack))
            record_at = b - offsets.max()
            stencil_times = np.round(record_at + offsets, _TIME_DECIMALS) if is_recording else np.empty(0)
            in_segment = sample_times[(sample_times > a) & (sample_times <= b)]
            request = np.unique(np.concatenate([[a, b], in_segment, stencil_times]))
            times = torch.as_tensor(request, dtype=dtype, device=x0.device)
            solution = odeint(system, tuple(state), times, method=solver.method, rtol=solver.rtol,
                              atol=solver.atol, options=dict(solver.options or {}))
            at = {float(t): i for i, t in enumerate(request)}
            state_at = lambda t: State(*(part[at[float(t)]] for part in solution))  # noqa: E731
            if in_segment.size:
                chunk = sample(system, times[[at[float(t)] for t in in_segment]], [state_at(t) for t in in_segment])
                bad = _first_bad_time(chunk)
                if bad is not None:
                    chunk = {k: (v[:bad] if k == "t" else v[:, :bad]) for k, v in chunk.items()}
                if chunk["t"].numel():
                    chunks.append(chunk)
                    for callback in callbacks:
                        callback(chunk)
                if bad is not None:
                    status, message = "diverged", f"a non-finite value after t = {float(request[0]):.6g} s"
                    break
            state = state_at(b)
            t_reached = float(b)
            if not all(torch.isfinite(part).all() for part in state):
                status, message = "diverged", f"a non-finite value before t = {t_reached:.6g} s"
                break
            if is_recording:
                system.record(float(record_at), [state_at(t) for t in stencil_times])
            if progress is not None:
                progress.update(float(b - a))
    except KeyboardInterrupt:
        status, message = "interrupted", f"interrupted after t = {t_reached:.6g} s"
    samples = {key: torch.cat([c[key] for c in chunks], dim=0 if key == "t" else 1) for key in chunks[0]} \
        if chunks else {}
    return SimulationResult(samples=samples, final_state=state, status=status, t_final=t_reached, nfe=system.nfe,
                            wall_time_s=time.perf_counter() - started, message=message)
