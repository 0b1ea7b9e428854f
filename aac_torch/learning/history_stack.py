"""The history stack of concurrent learning: recorded points {x_j, u_j, xdot_j} chosen to maximise excitation."""

from __future__ import annotations

import torch


class HistoryStack:
    """M recorded points for each of B runs, kept in the form the CL law uses.

    A point j holds calY_j = (u_j^T kron I_n) Y(x_j) (n, p) and target_j = xdot_j - (u_j^T kron I_n) y0(x_j) (n), so
    that target_j = calY_j theta for exact data. Until the stack is full a candidate is appended; after that it
    replaces the point whose removal leaves the largest lambda_min(sum calY^T calY), and only if that raises the
    current lambda_min (the singular-value maximising rule of Chowdhary & Johnson, 2011). Decisions are per run.

    The sums sum calY^T calY (``information``), sum calY^T target (``correlation``), their lambda_min and the
    finite-excitation test (:meth:`excitation`) change only when the stack does, and are computed then, not at each
    evaluation of the law.
    """

    def __init__(self, size: int, batch_size: int, n: int, p: int, dtype: torch.dtype, device: torch.device | str):
        self.size = size
        self.count = 0
        self.regressors = torch.zeros(batch_size, size, n, p, dtype=dtype, device=device)
        self.targets = torch.zeros(batch_size, size, n, dtype=dtype, device=device)
        self.times = torch.full((batch_size, size), float("nan"), dtype=dtype, device=device)
        self.replacements = torch.zeros(batch_size, dtype=torch.long, device=device)
        self._excitation: tuple | None = None
        self._refresh()

    def _refresh(self) -> None:
        batch, size, n, p = self.regressors.shape
        stacked = self.regressors.reshape(batch, size * n, p)  # the M points' calY one above the other
        self.information = stacked.transpose(1, 2) @ stacked  # sum calY^T calY: (B, p, p)
        self.correlation = (self.targets.reshape(batch, 1, size * n) @ stacked)[:, 0]  # sum calY^T target: (B, p)
        self.lambda_min = torch.linalg.eigvalsh(self.information)[:, 0]

    def excitation(self, threshold: float) -> tuple[torch.Tensor, bool, bool]:
        """(lambda_min > threshold per run (B,) bool, whether every run passes, whether any does), evaluated once
        for each lambda_min the stack holds (the law asks at every evaluation)."""
        cached = self._excitation
        if cached is None or cached[0] is not self.lambda_min or cached[1] != threshold:
            mask = self.lambda_min > threshold
            cached = self._excitation = (self.lambda_min, threshold, mask, bool(mask.all()), bool(mask.any()))
        return cached[2:]

    @property
    def full(self) -> bool:
        return self.count >= self.size

    def offer(self, regressor: torch.Tensor, target: torch.Tensor, time: float) -> torch.Tensor:
        """Offer one candidate per run: regressor (B, n, p), target (B, n). Returns the (B,) mask of runs that took it."""
        batch = regressor.shape[0]
        if not self.full:
            self.regressors[:, self.count] = regressor
            self.targets[:, self.count] = target
            self.times[:, self.count] = time
            self.count += 1
            self._refresh()
            return torch.ones(batch, dtype=torch.bool, device=regressor.device)
        candidate = regressor.transpose(1, 2) @ regressor  # (B, p, p)
        slots = self.regressors.transpose(2, 3) @ self.regressors  # (B, M, p, p)
        swapped = self.information[:, None] - slots + candidate[:, None]
        best_lambda, best_slot = torch.linalg.eigvalsh(swapped)[..., 0].max(dim=1)
        accept = best_lambda > self.lambda_min
        rows = torch.nonzero(accept).flatten()
        if rows.numel():
            columns = best_slot[rows]
            self.regressors[rows, columns] = regressor[rows]
            self.targets[rows, columns] = target[rows]
            self.times[rows, columns] = time
            self.replacements[rows] += 1
            self._refresh()
        return accept
