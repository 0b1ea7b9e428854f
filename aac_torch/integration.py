"""torchdiffeq solvers driven segment by segment, for a right-hand side that changes only at known instants.

The closed loop's right-hand side changes when the history stack takes a point or a diverged run is frozen, and at no
other time. Between such changes nothing calls for a new solver start: :class:`ContinuedSolver` keeps one adaptive
torchdiffeq solver (its step size, its last evaluation) across the stack's recording times and restarts it, with the
step size it had, only where the right-hand side did change. Restarting at every recording costs an evaluation, an
initial-step search and a few short steps each time: more than half the evaluations of a paper run (benchmarks/).

A step may run past a recording time whose offer the stack then turns down; the right-hand side was the same on both
sides of it, so the step stands. Where the stack did change, the solver restarts from the dense-output state at that
time and the part of the step beyond it is discarded.

:class:`SegmentSolver` calls ``torchdiffeq.odeint`` afresh for every segment: the fixed-grid methods, and
``solver.continued: false`` for comparison.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import torch
from torchdiffeq import odeint
from torchdiffeq._impl.interp import _interp_fit
from torchdiffeq._impl.misc import _check_inputs, _compute_error_ratio, _flat_to_shape, _optimal_step_size
from torchdiffeq._impl.odeint import SOLVERS as TORCHDIFFEQ_SOLVERS
from torchdiffeq._impl.rk_common import RKAdaptiveStepsizeODESolver

# torchdiffeq's private API used here (pinned in pyproject.toml): _check_inputs (tuple state -> flat tensor, the norm,
# the perturb wrapper), the solver classes with their tableaus and settings, _before_integrate (the initial step),
# _compute_error_ratio, _optimal_step_size and _interp_fit.

States = list[tuple[torch.Tensor, ...]]


def is_adaptive(method: str) -> bool:
    return issubclass(TORCHDIFFEQ_SOLVERS[method], RKAdaptiveStepsizeODESolver)


class SegmentSolver:
    """``odeint`` from the last state reached to the times asked for: one solver start per :meth:`advance`."""

    def __init__(self, func: Callable, t0: float, y0: tuple[torch.Tensor, ...], method: str, rtol: float, atol: float,
                 options: dict[str, Any]):
        self.func, self.method, self.rtol, self.atol, self.options = func, method, rtol, atol, options
        self.restart(t0, y0)

    def restart(self, t: float, y: tuple[torch.Tensor, ...]) -> None:
        """Go on from state y at time t (the right-hand side may have changed)."""
        self.t, self.y = t, tuple(y)

    def advance(self, times: Sequence[float]) -> States:
        """The states at increasing ``times`` after the current time; the last becomes the current state."""
        grid = torch.as_tensor([self.t, *times], dtype=torch.float64, device=self.y[0].device)
        solution = odeint(self.func, self.y, grid.to(self.y[0].dtype), method=self.method, rtol=self.rtol,
                          atol=self.atol, options=dict(self.options))
        states = [tuple(part[i] for part in solution) for i in range(1, len(grid))]
        self.restart(float(times[-1]), states[-1])
        return states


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
                 options: dict[str, Any]):
        if not is_adaptive(method):
            raise ValueError(f"{method} is not an adaptive Runge-Kutta method")
        unsupported = sorted(set(options) & set(self.UNSUPPORTED_OPTIONS))
        if unsupported:
            raise ValueError(f"solver options {unsupported} need solver.continued: false")
        y0 = tuple(y0)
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
        state = solver.rk_state
        self.t0 = self.t1 = state.t1  # the last accepted step, [t0, t1]
        self.y1, self.f1, self.dt = state.y1, state.f1, state.dt
        self.coefficients: torch.Tensor | None = None  # (5, D) of its interpolant in x = (t - t0) / (t1 - t0)

    def _flat(self, y: tuple[torch.Tensor, ...]) -> torch.Tensor:
        return torch.cat([part.reshape(-1) for part in y])

    def restart(self, t: float, y: tuple[torch.Tensor, ...]) -> None:
        """Go on from state y at time t with a fresh evaluation of the right-hand side and the current step size."""
        flat = self._flat(y)
        self.t0 = self.t1 = torch.as_tensor(t, dtype=self.solver.dtype, device=flat.device)
        self.y1, self.f1, self.coefficients = flat, self.func(self.t1, flat), None

    def advance(self, times: Sequence[float]) -> States:
        """The states at increasing ``times`` after the current time (dense output where a step passes them)."""
        pending, out, steps = list(times), [], 0
        while pending:
            covered = 0
            while covered < len(pending) and pending[covered] <= self.t1:
                covered += 1
            if covered:
                out.extend(self._dense(pending[:covered]))
                pending = pending[covered:]
            if pending:
                assert steps < self.solver.max_num_steps, f"max_num_steps exceeded ({self.solver.max_num_steps})"
                self._step()
                steps += 1
        return [tuple(_flat_to_shape(flat, (), self.shapes)) for flat in out]

    def _dense(self, times: list[float]) -> list[torch.Tensor]:
        if self.coefficients is None:  # just restarted: the only time covered is the current one
            return [self.y1] * len(times)
        x = (torch.as_tensor(times, dtype=self.t1.dtype, device=self.y1.device) - self.t0) / (self.t1 - self.t0)
        powers = x[:, None].to(self.y1.dtype) ** torch.arange(5, device=self.y1.device)
        return list(powers @ self.coefficients)

    def _step(self) -> None:
        """One attempt, accepted or not, with torchdiffeq's tableau, error norm and step-size rule."""
        s = self.solver
        dt = self.dt if torch.isfinite(self.dt) else s.min_step
        dt = dt.clamp(s.min_step, s.max_step)
        t0, y0, f0 = self.t1, self.y1, self.f1
        assert t0 + dt > t0, f"underflow in dt {dt.item()}"
        assert torch.isfinite(y0).all(), "non-finite values in state `y`"
        t1 = t0 + dt
        h = dt.to(y0.dtype)
        k = y0.new_empty(len(self._stages) + 1, y0.numel())  # one row per stage
        k[0] = f0
        for i, (alpha, beta) in enumerate(self._stages):
            yi = y0 + (beta * h) @ k[:i + 1]
            k[i + 1] = self.func(t1 if alpha == 1.0 else t0 + alpha * dt, yi)
        y1 = yi if self._fsal else y0 + (s.tableau.c_sol * h) @ k
        error = (s.tableau.c_error * h) @ k
        ratio = _compute_error_ratio(error, s.rtol, s.atol, y0, y1, s.norm)
        if (ratio <= 1 and dt <= s.max_step) or dt <= s.min_step:
            f1 = k[-1]
            y_mid = y0 + (s.mid * h) @ k
            self.coefficients = torch.stack(_interp_fit(y0, y1, y_mid, f0, f1, h))
            self.t0, self.t1, self.y1, self.f1 = t0, t1, y1, f1
        self.dt = _optimal_step_size(dt, ratio, s.safety, s.ifactor, s.dfactor, s.order).clamp(s.min_step, s.max_step)
