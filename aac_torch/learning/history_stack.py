"""The history stack of concurrent learning: recorded points {x_j, u_j, xdot_j} chosen to maximise excitation."""

from __future__ import annotations

from typing import NamedTuple

import torch

from aac_torch.checkpoint import copies, load_copies


class StackRows(NamedTuple):
    """What the CL law reads of a history stack, for some of its runs (the rows a solver step evaluates)."""

    information: torch.Tensor  # (R, p, p)
    correlation: torch.Tensor  # (R, p)
    excited: torch.Tensor  # (R,)
    every_excited: bool
    any_excited: bool


def smallest_eigenvalue(matrices: torch.Tensor) -> torch.Tensor:
    """lambda_min of symmetric matrices (..., p, p): in closed form for p <= 2 (the paper's plants have p = 2 and 1),
    where it costs a few elementwise operations against eigvalsh's per-matrix LAPACK call (a 1024-run batch offers
    20480 2x2 matrices at each recording); eigvalsh beyond."""
    p = matrices.shape[-1]
    if p == 1:
        return matrices[..., 0, 0]
    if p == 2:
        a, b, c = matrices[..., 0, 0], matrices[..., 0, 1], matrices[..., 1, 1]
        return 0.5 * (a + c) - torch.hypot(0.5 * (a - c), b)
    return torch.linalg.eigvalsh(matrices)[..., 0]


class HistoryStack:
    """M recorded points for each of B runs, kept in the form the CL law uses.

    A point j holds calY_j = (u_j^T kron I_n) Y(x_j) (n, p) and target_j = xdot_j - (u_j^T kron I_n) y0(x_j) (n), so
    that target_j = calY_j theta for exact data. Until the stack is full a candidate is appended; after that it
    replaces the point whose removal leaves the largest lambda_min(sum calY^T calY), and only if that raises the
    current lambda_min (the singular-value maximising rule of Chowdhary & Johnson, 2011). Decisions are per run.

    The sums sum calY^T calY (``information``), sum calY^T target (``correlation``), their lambda_min and the
    finite-excitation test lambda_min > ``threshold`` (``excited``, ``every_excited``, ``any_excited``) change only when
    the stack does, and are computed then, not at each evaluation of the law.
    """

    def __init__(self, size: int, batch_size: int, n: int, p: int, dtype: torch.dtype, device: torch.device | str,
                 threshold: float):
        self.size = size
        self.threshold = threshold
        self.count = 0
        self.regressors = torch.zeros(batch_size, size, n, p, dtype=dtype, device=device)
        self.targets = torch.zeros(batch_size, size, n, dtype=dtype, device=device)
        self.times = torch.full((batch_size, size), float("nan"), dtype=dtype, device=device)
        self.replacements = torch.zeros(batch_size, dtype=torch.long, device=device)
        self._refresh()

    def _refresh(self, runs: torch.Tensor | None = None) -> None:
        """The sums and tests from the points, of every run or of the runs ``runs`` (R,), whose points changed."""
        if runs is not None and self._without is not None:
            # new tensors, not changed in place: the samples taken before hold the earlier lambda_min
            regressors = self.regressors[runs]
            information, correlation = self._sums(regressors, self.targets[runs])
            lambda_min = smallest_eigenvalue(information)
            threshold = self.threshold[runs] if isinstance(self.threshold, torch.Tensor) else self.threshold
            self.information = self.information.index_put((runs,), information)
            self.correlation = self.correlation.index_put((runs,), correlation)
            self.lambda_min = self.lambda_min.index_put((runs,), lambda_min)
            self.excited = self.excited.index_put((runs,), lambda_min > threshold)
            self._without[runs] = information[:, None] - regressors.transpose(2, 3) @ regressors
        else:
            self.information, self.correlation = self._sums(self.regressors, self.targets)
            self.lambda_min = smallest_eigenvalue(self.information)
            self.excited = self.lambda_min > self.threshold  # (B,): finite excitation (Assumption ass:FiniteExcitation)
            # best_swap's sums without each slot: a full stack changes at few of the recordings it is offered a
            # point at
            self._without = self._without_each() if self.full else None
        self.every_excited, self.any_excited = bool(self.excited.all()), bool(self.excited.any())

    @staticmethod
    def _sums(regressors: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(sum calY^T calY (B, p, p), sum calY^T target (B, p)) of points (B, M, n, p) and (B, M, n)."""
        batch, size, n, p = regressors.shape
        stacked = regressors.reshape(batch, size * n, p)  # the M points' calY one above the other
        return stacked.transpose(1, 2) @ stacked, (targets.reshape(batch, 1, size * n) @ stacked)[:, 0]

    CARRIED = ("regressors", "targets", "times", "replacements")  # the rest follows from them

    def state_dict(self) -> dict:
        """Copies of the points and counters (a checkpoint's part); the sums are computed again on loading."""
        return {"count": self.count, **copies(self, self.CARRIED)}

    def load_state_dict(self, state: dict) -> None:
        load_copies(self, state, self.CARRIED, "stack state")
        self.count = int(state["count"])
        self._refresh()

    def select(self, runs: torch.Tensor) -> HistoryStack:
        """A copy of the stack of the runs ``runs`` (R,) alone, as a batch of R runs."""
        threshold = self.threshold[runs] if isinstance(self.threshold, torch.Tensor) else self.threshold
        batch, size, n, p = self.regressors.shape
        stack = HistoryStack(size, len(runs), n, p, self.regressors.dtype, self.regressors.device, threshold)
        stack.load_state_dict({"count": self.count, **{name: getattr(self, name)[runs] for name in self.CARRIED}})
        return stack

    def rows(self, runs: torch.Tensor) -> StackRows:
        """The sums of the runs ``runs`` (R,), for the law evaluated on those rows only."""
        excited = self.excited[runs]
        return StackRows(self.information[runs], self.correlation[runs], excited, bool(excited.all()),
                         bool(excited.any()))

    def _without_each(self) -> torch.Tensor:
        """sum calY^T calY without each slot's point: (B, M, p, p)."""
        return self.information[:, None] - self.regressors.transpose(2, 3) @ self.regressors

    @property
    def full(self) -> bool:
        return self.count >= self.size

    def best_swap(self, regressor: torch.Tensor, runs: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """For a full stack and a candidate calY (B, n, p) (or (R, n, p) of the runs ``runs``): whether swapping it in
        raises lambda_min (B,) bool, and the slot it would replace (B,), the one whose removal leaves the largest
        lambda_min. Tensors only."""
        candidate = regressor.transpose(1, 2) @ regressor  # (B, p, p)
        without = self._without_each() if self._without is None else self._without
        lambda_min = self.lambda_min
        if runs is not None:
            without, lambda_min = without[runs], lambda_min[runs]
        best_lambda, best_slot = smallest_eigenvalue(without + candidate[:, None]).max(dim=1)
        return best_lambda > lambda_min, best_slot

    def offer(self, regressor: torch.Tensor, target: torch.Tensor, time: float,
              swap: tuple[torch.Tensor, torch.Tensor] | None = None,
              offered: torch.Tensor | None = None) -> torch.Tensor:
        """Offer one candidate per run: regressor (B, n, p), target (B, n). Returns the (B,) mask of runs that took it.
        ``swap`` is :meth:`best_swap` of the regressor where the caller has it (computed here otherwise). Once the
        stack is full only the runs ``offered`` ((B,) mask; None: all) may take it (a frozen run's stack stays as it
        froze); until then every run appends, since they fill together."""
        batch = regressor.shape[0]
        if not self.full:
            self.regressors[:, self.count] = regressor
            self.targets[:, self.count] = target
            self.times[:, self.count] = time
            self.count += 1
            self._refresh()
            return torch.ones(batch, dtype=torch.bool, device=regressor.device)
        accept, best_slot = self.best_swap(regressor) if swap is None else swap
        if offered is not None:
            accept = accept & offered
        rows = torch.nonzero(accept).flatten()
        if rows.numel():
            self._replace(rows, best_slot[rows], regressor[rows], target[rows], time)
            self._refresh()
        return accept

    def offer_rows(self, runs: torch.Tensor, regressor: torch.Tensor, target: torch.Tensor,
                   time: float | torch.Tensor) -> torch.Tensor:
        """:meth:`offer` to a full stack of the runs ``runs`` (R,) alone: their candidates regressor (R, n, p) and
        target (R, n), at ``time`` (one, or (R,)). Returns the (R,) mask of those that took theirs; the other runs'
        points and sums are left as they are."""
        if not self.full:
            raise ValueError("offer_rows: the stack is not full (a filling stack appends for every run at once)")
        accept, best_slot = self.best_swap(regressor, runs)
        if bool(accept.any()):
            self._replace(runs[accept], best_slot[accept], regressor[accept], target[accept],
                          time[accept] if isinstance(time, torch.Tensor) and time.ndim else time)
            self._refresh(runs[accept])
        return accept

    def _replace(self, rows: torch.Tensor, slots: torch.Tensor, regressor: torch.Tensor, target: torch.Tensor,
                 time: float | torch.Tensor) -> None:
        """The candidates regressor (K, n, p) and target (K, n) of the runs ``rows`` (K,) in their ``slots`` (K,),
        recorded at ``time``; the sums are the caller's to refresh."""
        self.regressors[rows, slots] = regressor
        self.targets[rows, slots] = target
        self.times[rows, slots] = time
        self.replacements[rows] += 1
