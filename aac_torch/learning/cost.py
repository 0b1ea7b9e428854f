"""The local cost r(xbar, u) = Q(xbar) + u^T R u (eq:localCost).

The paper asks only that Q(xbar) be a positive definite function and R = R^T > 0. Q is a matrix (the quadratic case,
:class:`QuadraticStateCost`) or any callable xbar (B, n) -> (B,): a plain function or an ``nn.Module``.
"""

from __future__ import annotations

from typing import Callable, Sequence, Union

import torch
from torch import nn

from aac_torch.errors import ConfigError

StateCost = Callable[[torch.Tensor], torch.Tensor]  # xbar (B, n) -> Q(xbar) (B,)
MatrixForm = Union[float, Sequence[float], Sequence[Sequence[float]], torch.Tensor]  # s I, a diagonal or a matrix


def as_matrix(value: MatrixForm, size: int, key: str) -> torch.Tensor:
    """A square matrix from config: a scalar s gives s I, a flat list its diagonal, a nested list the matrix; ``key``
    is the argument's name, for the error."""
    try:
        matrix = torch.as_tensor(value, dtype=torch.get_default_dtype())
    except (TypeError, ValueError, RuntimeError):
        raise ConfigError(key, f"a number, a list of {size} or a {size}x{size} matrix", value) from None
    if matrix.ndim == 0:
        matrix = matrix * torch.eye(size)
    elif matrix.ndim == 1 and matrix.shape[0] == size:
        matrix = torch.diag(matrix)
    if matrix.shape != (size, size):
        raise ConfigError(key, f"a number, a list of {size} or a {size}x{size} matrix", value)
    if not torch.isfinite(matrix).all():
        raise ConfigError(key, "finite entries", value)
    return matrix


def _check_symmetric(matrix: torch.Tensor, key: str, value: object) -> None:
    if not torch.allclose(matrix, matrix.T, rtol=1e-10, atol=1e-12):
        raise ConfigError(key, "a symmetric matrix", value)


class QuadraticStateCost(nn.Module):
    """Q(xbar) = xbar^T Q xbar with Q symmetric positive semidefinite (a number s means s I, a list the diagonal,
    a nested list the matrix).

    Parameters
    ----------
    n : int
        The state size.
    Q : float | Sequence[float] | Sequence[Sequence[float]] | torch.Tensor
        The symmetric positive semidefinite matrix Q: a number s means s I, a list the diagonal, a nested list the
        matrix.
    """

    def __init__(self, n: int, Q: MatrixForm = 1.0):
        super().__init__()
        matrix = as_matrix(Q, n, "Q")
        _check_symmetric(matrix, "Q", Q)
        if torch.linalg.eigvalsh(matrix).min() < -1e-12 * max(1.0, matrix.abs().max().item()):
            raise ConfigError("Q", "a positive semidefinite matrix", Q)
        self.register_buffer("Q", matrix)

    def forward(self, xbar: torch.Tensor) -> torch.Tensor:
        return ((xbar @ self.Q) * xbar).sum(dim=-1)


def _check_state_cost(function: StateCost, n: int, key: str) -> None:
    """A user's Q(xbar) must map (B, n) to finite, non-negative (B,), zero at xbar = 0 (a positive definite
    function, checked at a few points only)."""
    probe = torch.cat([torch.zeros(1, n), torch.linspace(-1.0, 1.0, 3 * n).reshape(3, n)])
    try:
        values = function(probe)
    except Exception as error:  # noqa: BLE001 - any failure of user code is a config problem here
        raise ConfigError(key, "a callable Q(xbar) taking xbar of shape (B, n)",
                          f"{type(error).__name__}: {error}") from None
    if not isinstance(values, torch.Tensor) or values.shape != (probe.shape[0],):
        raise ConfigError(key, f"Q(xbar) of shape (B,) for xbar of shape (B, {n})",
                          tuple(values.shape) if isinstance(values, torch.Tensor) else type(values).__name__)
    if not torch.isfinite(values).all() or (values < 0).any() or values[0].abs() > 1e-12:
        raise ConfigError(key, "a positive definite function: finite, >= 0, and 0 at xbar = 0",
                          [round(v, 6) for v in values.tolist()])


class Cost(nn.Module):
    """r(xbar, u) = Q(xbar) + u^T R u (eq:localCost).

    ``Q`` (the matrix) is None when the state cost is not quadratic; ``state_function`` is Q(xbar) in every case.

    Parameters
    ----------
    n : int
        The state size (the builder passes the plant's).
    m : int
        The input size (the builder passes the plant's).
    Q : float | Sequence[float] | Sequence[Sequence[float]] | Callable[[torch.Tensor], torch.Tensor]
        The state cost Q(xbar), quadratic xbar^T Q xbar or any positive definite function (B, n) -> (B,). The
        quadratic one in matrix form: a number s means s I, a list the diagonal, a nested list the matrix; a
        function or an ``nn.Module`` (registered, so it moves with ``.to``) from config is a node
        ``{_target_: mymodule.my_cost, ...}``: a function is called as f(xbar, **other keys), a class built with them.
    R : float | Sequence[float] | Sequence[Sequence[float]]
        The input weight, symmetric positive definite, in the matrix forms of Q.
    """

    def __init__(self, n: int, m: int, Q: MatrixForm | StateCost = 1.0, R: MatrixForm = 1.0):
        super().__init__()
        if callable(Q):
            _check_state_cost(Q, n, "Q")
            self.state_function = Q
        else:  # a number, a list or a nested list (lists may arrive as OmegaConf ListConfig)
            self.state_function = QuadraticStateCost(n, Q)
        r_matrix = as_matrix(R, m, "R")
        _check_symmetric(r_matrix, "R", R)
        if torch.linalg.eigvalsh(r_matrix).min() <= 0:
            raise ConfigError("R", "a positive definite matrix", R)
        self.register_buffer("R", r_matrix)
        self.register_buffer("R_inv", torch.linalg.inv(r_matrix))

    @property
    def Q(self) -> torch.Tensor | None:
        """The matrix of a quadratic state cost; None for any other Q(xbar)."""
        return self.state_function.Q if isinstance(self.state_function, QuadraticStateCost) else None

    def state_cost(self, xbar: torch.Tensor) -> torch.Tensor:
        """Q(xbar): (B,)."""
        return self.state_function(xbar)

    def control_cost(self, u: torch.Tensor) -> torch.Tensor:
        """u^T R u: (B,)."""
        return ((u @ self.R) * u).sum(dim=-1)

    def forward(self, xbar: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.state_cost(xbar) + self.control_cost(u)


class QuadraticCost(Cost):
    """r = xbar^T Q xbar + u^T R u with Q a matrix (symmetric positive semidefinite).

    Parameters
    ----------
    n : int
        The state size.
    m : int
        The input size.
    Q : float | Sequence[float] | Sequence[Sequence[float]]
        The symmetric positive semidefinite state weight: a number s means s I, a list the diagonal, a nested list
        the matrix.
    R : float | Sequence[float] | Sequence[Sequence[float]]
        The input weight, symmetric positive definite, in the matrix forms of Q.
    """

    def __init__(self, n: int, m: int, Q: MatrixForm = 1.0, R: MatrixForm = 1.0):
        if callable(Q):
            raise ConfigError("Q", "a matrix (number, list, nested list) for the quadratic cost", Q)
        super().__init__(n, m, Q, R)
