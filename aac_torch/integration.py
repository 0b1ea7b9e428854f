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
from torchdiffeq._impl.misc import _check_inputs, _flat_to_shape
from torchdiffeq._impl.odeint import SOLVERS as TORCHDIFFEQ_SOLVERS
from torchdiffeq._impl.rk_common import RKAdaptiveStepsizeODESolver, _RungeKuttaState

# torchdiffeq's private API used here (pinned in pyproject.toml): _check_inputs (tuple state -> flat tensor, the norm,
# the perturb wrapper), the solver classes, and an adaptive solver's rk_state, _before_integrate and _advance.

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
    """One adaptive torchdiffeq solver carried across segments; :meth:`restart` only where the right-hand side
    changed, keeping the step size."""

    def __init__(self, func: Callable, t0: float, y0: tuple[torch.Tensor, ...], method: str, rtol: float, atol: float,
                 options: dict[str, Any]):
        if not is_adaptive(method):
            raise ValueError(f"{method} is not an adaptive Runge-Kutta method")
        y0 = tuple(y0)
        grid = torch.tensor([t0, t0 + 1.0], dtype=y0[0].dtype, device=y0[0].device)
        self.shapes, flat_func, flat_y0, grid, rtol, atol, method, options, _, _ = _check_inputs(
            func, y0, grid, rtol, atol, method, dict(options), None, TORCHDIFFEQ_SOLVERS)
        self.solver = TORCHDIFFEQ_SOLVERS[method](func=flat_func, y0=flat_y0, rtol=rtol, atol=atol, **options)
        self.solver._before_integrate(grid)  # f(t0, y0) and the initial step search, once

    def _flat(self, y: tuple[torch.Tensor, ...]) -> torch.Tensor:
        return torch.cat([part.reshape(-1) for part in y])

    def restart(self, t: float, y: tuple[torch.Tensor, ...]) -> None:
        """Go on from state y at time t with a fresh evaluation of the right-hand side and the current step size."""
        solver, flat = self.solver, self._flat(y)
        t = torch.as_tensor(t, dtype=solver.dtype, device=flat.device)
        f = solver.func(t, flat)
        solver.rk_state = _RungeKuttaState(flat, f, t, t, solver.rk_state.dt, [flat] * 5)

    def advance(self, times: Sequence[float]) -> States:
        """The states at increasing ``times`` after the current time (dense output where a step passes them)."""
        flats = [self.solver._advance(torch.as_tensor(t, dtype=self.solver.dtype)) for t in times]
        return [tuple(_flat_to_shape(flat, (), self.shapes)) for flat in flats]

    @property
    def step_size(self) -> float:
        return float(self.solver.rk_state.dt)
