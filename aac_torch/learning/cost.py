"""The local cost r(xbar, u) = Q(xbar) + u^T R u (eq:localCost).

The paper asks only that Q(xbar) be a positive definite function and R = R^T > 0. Q is a matrix (the quadratic case,
:class:`QuadraticStateCost`) or any callable ``Q(xbar, *, x=None, theta=None) -> (B,)``: a plain function or an
``nn.Module``. The signature of a state cost (and of a known optimal value V*, ``optimal_value``):

    Q(xbar)                       xbar (..., n): the regulation error x - x_d
    Q(xbar, x=..., theta=...)     also the state x (..., n) and the run's TRUE parameters theta (..., p)

A function declares what it reads by its keyword arguments (``x``, ``theta``, or ``**kwargs`` for both), found with
inspect.signature once; one that takes neither is called Q(xbar) as before. The closed loop passes each run's own
true theta (``plant.theta_true``, (B, p): different per run of a Monte Carlo batch), broadcast over any extra
leading or row dimensions of xbar (:func:`broadcast_theta`). Where a caller has no state or no theta (the cost used
alone), they arrive as None.
"""

from __future__ import annotations

import inspect
from typing import Callable, Sequence, Union

import torch
from torch import nn

from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, check_count
from aac_torch.module_parts import Part
from aac_torch.per_run import PerRunSettings, run_rows

StateCost = Callable[..., torch.Tensor]  # Q(xbar (B, n), *, x=None, theta=None) -> (B,)
PLANT_KEYWORDS = ("x", "theta")  # what a state cost or an optimal value may take beside xbar
MatrixForm = Union[float, Sequence[float], Sequence[Sequence[float]], torch.Tensor]  # s I, a diagonal or a matrix


def as_matrix(value: MatrixForm, size: int, key: str) -> torch.Tensor:
    """A square matrix from config: a scalar s gives s I, a flat list its diagonal, a nested list the matrix; ``key``
    is the argument's name, for the error."""
    matrix = as_numbers(value)
    if matrix is None:
        raise ConfigError(key, f"a number, a list of {size} or a {size}x{size} matrix", value)
    if matrix.ndim == 0:
        matrix = matrix * torch.eye(size)
    elif matrix.ndim == 1 and matrix.shape[0] == size:
        matrix = torch.diag(matrix)
    if matrix.shape != (size, size):
        raise ConfigError(key, f"a number, a list of {size} or a {size}x{size} matrix", value)
    if not torch.isfinite(matrix).all():
        raise ConfigError(key, "finite entries", value)
    return matrix


def quadratic_form(v: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """v^T M v over the last axis of v (..., k): M (k, k) shared by every row, or (B, k, k) one per run (a batch's
    per-run setting), laid out for v's rows as per-run settings are (:func:`~aac_torch.per_run.run_rows`)."""
    if matrix.ndim == 2:
        return torch.linalg.vecdot(v @ matrix, v)  # a product and a dot, two ops
    rows = run_rows(matrix, v.shape[0])  # (R, k, k)
    rows = rows.view(rows.shape[0], *(1,) * (v.ndim - 2), *rows.shape[1:])  # over v's other axes
    return torch.linalg.vecdot((v.unsqueeze(-2) @ rows).squeeze(-2), v)


def _check_symmetric(matrix: torch.Tensor, key: str, value: object) -> None:
    if not torch.allclose(matrix, matrix.T, rtol=1e-10, atol=1e-12):
        raise ConfigError(key, "a symmetric matrix", value)


def positive_definite(value: MatrixForm, size: int, key: str) -> torch.Tensor:
    """An input weight R from config or code, in :func:`as_matrix`'s forms: symmetric and positive definite, or a
    ConfigError on ``key``."""
    matrix = as_matrix(value, size, key)
    _check_symmetric(matrix, key, value)
    if torch.linalg.eigvalsh(matrix).min() <= 0:
        raise ConfigError(key, "a positive definite matrix", value)
    return matrix


class QuadraticStateCost(PerRunSettings, nn.Module):
    """Q(xbar) = xbar^T Q xbar with Q symmetric positive semidefinite (a number s means s I, a list the diagonal,
    a nested list the matrix). Q may hold one matrix per run (:class:`~aac_torch.per_run.PerRunSettings`).

    Parameters
    ----------
    n : int
        The state size.
    Q : float | Sequence[float] | Sequence[Sequence[float]] | torch.Tensor
        The symmetric positive semidefinite matrix Q: a number s means s I, a list the diagonal, a nested list the
        matrix.
    """

    per_run_settings = ("Q",)
    Q = Part()  # read at every evaluation (aac_torch/module_parts.py)

    def __init__(self, n: int, Q: MatrixForm = 1.0):
        super().__init__()
        matrix = as_matrix(Q, check_count("n", n), "Q")
        _check_symmetric(matrix, "Q", Q)
        if torch.linalg.eigvalsh(matrix).min() < -1e-12 * max(1.0, matrix.abs().max().item()):
            raise ConfigError("Q", "a positive semidefinite matrix", Q)
        self.register_buffer("Q", matrix)

    def forward(self, xbar: torch.Tensor) -> torch.Tensor:
        return quadratic_form(xbar, self.Q)


def plant_keywords(function: Callable) -> tuple[str, ...]:
    """Which of ``x`` and ``theta`` a state cost (or an optimal value) takes as keyword arguments: those it names,
    both for ``**kwargs``, none where its signature cannot be read. An ``nn.Module`` is read through its forward."""
    target = function.forward if isinstance(function, nn.Module) else function
    try:
        parameters = inspect.signature(target).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature: called Q(xbar)
        return ()
    if any(item.kind is item.VAR_KEYWORD for item in parameters):
        return PLANT_KEYWORDS
    names = {item.name for item in parameters if item.kind in (item.POSITIONAL_OR_KEYWORD, item.KEYWORD_ONLY)}
    return tuple(name for name in PLANT_KEYWORDS if name in names)


def broadcast_theta(theta: torch.Tensor | None, xbar: torch.Tensor) -> torch.Tensor | None:
    """theta for every point of ``xbar`` (..., n): (..., p).

    ``theta`` is (p,) (every run), or (B, p), one row per run, for xbar (B, ..., n) (run b's points first along
    the batch axis, any dims after it: extra points x_k of each run) or for xbar (B * S, n) (S rows per run,
    run-major: row b * S + s is run b, the layout of ``DriftFreePlant.theta_rows``)."""
    if theta is None:
        return None
    points = xbar.shape[:-1]
    if theta.ndim == 1:
        return theta.expand(*points, theta.shape[0])
    runs, p = theta.shape
    if not points or (points[0] != runs and (xbar.ndim != 2 or points[0] % runs)):
        raise ValueError(f"theta of {runs} runs for points of shape {tuple(points)}")
    if points[0] != runs:  # S rows per run, run-major
        return theta.repeat_interleave(points[0] // runs, dim=0)
    return theta.reshape(runs, *([1] * (len(points) - 1)), p).expand(*points, p)


class PlantFunction:
    """A function of xbar and, where it asks for them, the state x and the true theta: a state cost Q or a known
    optimal value V*. Calls it with the keyword arguments it takes (:func:`plant_keywords`), theta broadcast."""

    def __init__(self, function: Callable):
        self.function, self.keywords = function, plant_keywords(function)
        # the project's quadratic Q without nn.Module's call machinery (no hooks on it): twice per evaluation
        self._direct = function.forward if type(function) is QuadraticStateCost else function

    def __call__(self, xbar: torch.Tensor, x: torch.Tensor | None = None,
                 theta: torch.Tensor | None = None) -> torch.Tensor:
        if not self.keywords:  # Q(xbar) alone, the common case: called twice per evaluation of the laws
            return self._direct(xbar)
        given = {"x": x, "theta": broadcast_theta(theta, xbar) if "theta" in self.keywords else None}
        return self.function(xbar, **{key: given[key] for key in self.keywords})


def check_plant_function(function: Callable, n: int, p: int | None, key: str, what: str = "Q") -> None:
    """A user's Q (or V*) must map xbar (B, n) to finite, non-negative (B,), zero at xbar = 0 (a positive definite
    function, checked at a few points only), with x = xbar there and theta = 1 (p of them; None where p is
    unknown)."""
    probe = torch.cat([torch.zeros(1, n), torch.linspace(-1.0, 1.0, 3 * n).reshape(3, n)])
    theta = None if p is None else torch.ones(p)
    try:
        values = PlantFunction(function)(probe, x=probe, theta=theta)
    except Exception as error:  # noqa: BLE001 - any failure of user code is a config problem here
        raise ConfigError(key, f"a callable {what}(xbar, *, x=None, theta=None) taking xbar of shape (B, n)",
                          f"{type(error).__name__}: {error}") from None
    if not isinstance(values, torch.Tensor) or values.shape != (probe.shape[0],):
        raise ConfigError(key, f"{what}(xbar) of shape (B,) for xbar of shape (B, {n})",
                          tuple(values.shape) if isinstance(values, torch.Tensor) else type(values).__name__)
    if not torch.isfinite(values).all() or (values < 0).any() or values[0].abs() > 1e-12:
        raise ConfigError(key, "a positive definite function: finite, >= 0, and 0 at xbar = 0",
                          [round(v, 6) for v in values.tolist()])


OptimalValue = Union[StateCost, Sequence[float]]  # V*(xbar, *, x=None, theta=None) -> (B,), or its N weights


class Cost(PerRunSettings, nn.Module):
    """r(xbar, u) = Q(xbar) + u^T R u (eq:localCost).

    R (and with it R^-1) may hold one matrix per run (:class:`~aac_torch.per_run.PerRunSettings`), and so may a
    quadratic state cost's Q (:class:`QuadraticStateCost`): a sweep over the cost's weights is one batch.

    ``Q`` (the matrix) is None when the state cost is not quadratic; ``state_function`` is Q(xbar) in every case.

    Parameters
    ----------
    n : int
        The state size (the builder passes the plant's).
    m : int
        The input size (the builder passes the plant's).
    Q : float | Sequence[float] | Sequence[Sequence[float]] | Callable[..., torch.Tensor]
        The state cost Q(xbar), quadratic xbar^T Q xbar or any positive definite function (B, n) -> (B,). The
        quadratic one in matrix form: a number s means s I, a list the diagonal, a nested list the matrix; a
        function or an ``nn.Module`` (registered, so it moves with ``.to``) from config is a node
        ``{_target_: mymodule.my_cost, ...}``: a function is called as f(xbar, **other keys), a class built with them.
        A function that takes keyword arguments ``x`` and/or ``theta`` also gets the state and each run's true
        parameters, (B, p) (the module's docstring gives the signature).
    R : float | Sequence[float] | Sequence[Sequence[float]]
        The input weight, symmetric positive definite, in the matrix forms of Q.
    p : int | None
        The number of plant parameters (the builder passes the plant's), for the check of a Q or V* that takes
        theta; None: such a function is checked with theta = None.
    optimal_value : Callable[..., torch.Tensor] | Sequence[float] | None
        A known optimal value V*(xbar) of this cost on the run's plant, for metrics.json's ``critic_error``: a
        function (a node with a ``_target_``, the signature of Q, so V* may depend on x and theta), projected onto
        the run's basis by least squares (:func:`aac_torch.metrics.projected_weights`), or its N weights in the
        run's basis, a list. None: unknown (a linear plant with a quadratic cost still knows it from Riccati).
    """

    per_run_settings = ("R", "R_inv")
    R = Part()  # read at every evaluation (aac_torch/module_parts.py)

    def __init__(self, n: int, m: int, Q: MatrixForm | StateCost = 1.0, R: MatrixForm = 1.0, p: int | None = None,
                 optimal_value: OptimalValue | None = None):
        super().__init__()
        n, m = check_count("n", n), check_count("m", m)
        if callable(Q):
            check_plant_function(Q, n, p, "Q")
            self.state_function = Q
        else:  # a number, a list or a nested list (lists may arrive as OmegaConf ListConfig)
            self.state_function = QuadraticStateCost(n, Q)
        self._state_call = PlantFunction(self.state_function)
        r_matrix = positive_definite(R, m, "R")
        self.register_buffer("R", r_matrix)
        self.register_buffer("R_inv", torch.linalg.inv(r_matrix))
        self.optimal_value = _optimal_value(optimal_value, n, p)

    @property
    def Q(self) -> torch.Tensor | None:
        """The matrix of a quadratic state cost; None for any other Q(xbar)."""
        return self.state_function.Q if isinstance(self.state_function, QuadraticStateCost) else None

    @property
    def sees_plant(self) -> tuple[str, ...]:
        """Which of ``x`` and ``theta`` the state cost reads (empty for Q(xbar) alone)."""
        return self._state_call.keywords

    def state_cost(self, xbar: torch.Tensor, x: torch.Tensor | None = None,
                   theta: torch.Tensor | None = None) -> torch.Tensor:
        """Q(xbar): (...,), given the state x and the runs' true theta where it takes them (:class:`PlantFunction`)."""
        return self._state_call(xbar, x=x, theta=theta)

    def control_cost(self, u: torch.Tensor) -> torch.Tensor:
        """u^T R u: (...,)."""
        return quadratic_form(u, self.R)

    def forward(self, xbar: torch.Tensor, u: torch.Tensor, x: torch.Tensor | None = None,
                theta: torch.Tensor | None = None) -> torch.Tensor:
        """r = Q(xbar) + u^T R u, xbar (..., n) and u (..., m); ``x`` (..., n) and ``theta`` ((p,) or (B, p),
        broadcast over xbar's other dims: :func:`broadcast_theta`) for a state cost that reads them."""
        return self.state_cost(xbar, x=x, theta=theta) + self.control_cost(u)


def _optimal_value(value: OptimalValue | None, n: int, p: int | None) -> Callable | torch.Tensor | None:
    """V* as given: None, a checked function (:func:`check_plant_function`), or a flat tensor of weights (their
    number is checked against the basis by the builder, which knows it)."""
    if value is None:
        return None
    if callable(value):
        check_plant_function(value, n, p, "optimal_value", what="V*")
        return PlantFunction(value)
    weights = as_numbers(value)
    weights = torch.full((0, 0), float("nan")) if weights is None else weights
    if weights.ndim != 1 or not weights.numel() or not torch.isfinite(weights).all():
        raise ConfigError("optimal_value", "a function V*(xbar) (a node with a _target_) or a list of the basis' "
                          "weights, finite", value)
    return weights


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
