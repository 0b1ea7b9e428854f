"""Divergence of a run: a non-finite value, or a state, weight or estimate beyond its configured bound."""

from __future__ import annotations

import sys
from dataclasses import dataclass

import torch

from aac_torch.errors import ConfigError, number_of


@dataclass(frozen=True)
class Limits:
    """Bounds on norms that a sane run stays within; crossing one ends that run as diverged.

    A run that turns non-finite diverges too; in a batch a diverged run is frozen and the others go on.

    Parameters
    ----------
    state : float
        The bound on ||x||.
    weights : float
        The bound on ||Wc|| and ||Wa||.
    theta_hat : float
        The bound on ||theta_hat||.
    error_ratio : float
        ||xbar|| / ||xbar(0)|| beyond which a run has run away: it went this much further from the goal than it
        started. A runaway is caught before it turns stiff and holds a batch's shared step size down; a run that
        starts at the goal has no such bound, and inf turns it off.
    """

    state: float = 1e6  # ||x||
    weights: float = 1e6  # ||Wc|| and ||Wa||
    theta_hat: float = 1e6  # ||theta_hat||
    error_ratio: float = 5.0  # ||xbar(t)|| / ||xbar(0)||

    def __post_init__(self):
        for key in ("state", "weights", "theta_hat", "error_ratio"):
            number = number_of(getattr(self, key))
            if number is None or not number > 0:
                raise ConfigError(key, "a positive bound (inf: none)", getattr(self, key))

    BOUNDED = ("x", "Wc", "Wa", "theta_hat")

    def _given(self) -> tuple[float, ...]:
        return self.state, self.weights, self.weights, self.theta_hat

    def _bounds(self) -> tuple[float, ...]:
        # an inf bound is the largest float: a norm of inf (an entry that overflowed) still exceeds it
        return tuple(min(float(bound), sys.float_info.max) for bound in self._given())

    def _error_bound(self, initial_error: torch.Tensor) -> torch.Tensor:
        return torch.where(initial_error > 0, self.error_ratio * initial_error, torch.inf)  # none from the goal

    def problems(self, samples: dict[str, torch.Tensor],
                 initial_error: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """quantity that went wrong -> (B, S) bool, for samples (B, S, ...): a non-finite entry of any sample, a
        bounded norm beyond its bound, and (with ``initial_error`` (B,), ||xbar(0)|| per run) the ``error_ratio``
        bound. Tensor operations only, no branch on values (compiled with ``solver.compile``)."""
        batch, steps = samples["x"].shape[:2]
        problems = {f"non-finite {key}": ~torch.isfinite(value.reshape(batch, steps, -1)).all(dim=-1)
                    for key, value in samples.items() if key != "t"}
        for key, bound, given in zip(self.BOUNDED, self._bounds(), self._given()):
            problems[f"|{key}| > {float(given):g}"] = samples[key].norm(dim=-1) > bound  # NaN compares False
        if initial_error is not None:
            bound = self._error_bound(initial_error)
            problems[f"|xbar| > {self.error_ratio:g} |xbar(0)|"] = samples["xbar"].norm(dim=-1) > bound[:, None]
        return problems

    def exceeded(self, samples: dict[str, torch.Tensor], initial_error: torch.Tensor | None = None) -> torch.Tensor:
        """(B, S) bool: whether any of :meth:`problems` holds, what the simulation asks at every segment's end.

        In fewer operations than the problems one by one (a paper run checks 200 segments): a bounded part's norm
        is NaN or inf where one of its entries is not finite, so ``not norm <= bound`` is both of its tests, and the
        unbounded parts are tested for non-finite entries together; the norms are Tensor.norm's without its Python
        dispatch (half its time)."""
        batch, steps = samples["x"].shape[:2]
        others = [value.reshape(batch, steps, -1) for key, value in samples.items()
                  if key != "t" and key not in self.BOUNDED]
        masks = [~torch.isfinite(torch.cat(others, dim=-1)).all(dim=-1)] if others else []
        norm = torch.linalg.vector_norm
        masks += [~(norm(samples[key], dim=-1) <= bound) for key, bound in zip(self.BOUNDED, self._bounds())]
        if initial_error is not None:
            masks.append(norm(samples["xbar"], dim=-1) > self._error_bound(initial_error)[:, None])
        return torch.stack(masks).any(dim=0)

    def check(self, samples: dict[str, torch.Tensor],
              initial_error: torch.Tensor | None = None) -> tuple[torch.Tensor, list[list[str]]]:
        """samples (B, S, ...) -> (:meth:`exceeded`, per run the quantities that went wrong at its first bad
        sample). ``initial_error`` (B,) is ||xbar(0)|| per run, for the ``error_ratio`` bound (none without it).

        The reasons are looked up only for the runs that have a bad sample (an empty list for the others), all in
        one indexing: a Python loop over every run and quantity was most of a large batch's time."""
        problems = self.problems(samples, initial_error)
        masks = torch.stack(list(problems.values()))  # (quantities, B, S)
        bad = masks.any(dim=0)
        reasons: list[list[str]] = [[] for _ in range(bad.shape[0])]
        runs = torch.nonzero(bad.any(dim=1)).flatten()
        if runs.numel():
            first = bad[runs].float().argmax(dim=1)  # each bad run's first bad sample
            at_first = masks[:, runs, first].T.tolist()  # (bad runs, quantities)
            names = list(problems)
            for run, flags in zip(runs.tolist(), at_first):
                reasons[run] = [name for name, flag in zip(names, flags) if flag]
        return bad, reasons
