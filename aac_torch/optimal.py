"""The optimum a learner should approach: the optimal open-loop cost J*(x0) of a plant with its true theta.

    J*(x0) = min_u  int_0^T  Q(xbar) + u^T R u  dt,    xdot = g(x, theta_true) u,   x(0) = x0,  x(T) free

by a direct method: Hermite-Simpson collocation (separated form, 4th order) on a graded grid, solved by IPOPT through
CasADi, an optional extra (``pip install aac_torch[optimal]``), imported here only, when a solve is asked for.

The plant's g and the cost's Q are written once, in torch: CasADi calls them through :class:`_TorchPoints`, a
``casadi.Callback`` that evaluates vec(g) and Q at all collocation points at once (one batched torch call) and gives
its Jacobian by autograd (block diagonal: each point's values depend on that point only). IPOPT uses its
limited-memory Hessian, so no second derivatives are needed.

The grid is geometric: intervals grow by a constant ratio from the first to the last, ``grading`` times longer,
because the optimal state of a regulation problem moves fastest at the start and settles later (docs/optimality.md).
IPOPT starts from a guess, the learned (or rolled-out) trajectory where there is one: the optimum found is a local
one, near that guess, on a nonconvex problem.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.autograd import forward_ad

from aac_torch.errors import ConfigError, check_count, check_gains, described, dtype_name
from aac_torch.interrupts import held_interrupts
from aac_torch.learning.cost import Cost
from aac_torch.plants.base import DriftFreePlant

INSTALL = "pip install aac_torch[optimal]"
MIN_TOLERANCE = 1e-14  # IPOPT's tol: below the rounding of a cost of order 1
MAX_GRADING = 1e6  # beyond it the first interval is below the rounding of the horizon's


class SolverUnavailable(RuntimeError):
    """The optimal-control extra (CasADi) is not installed."""


def casadi_module() -> Any:
    """CasADi, imported on first use; :class:`SolverUnavailable` saying how to install it where it is missing."""
    try:
        import casadi  # noqa: PLC0415 - an optional extra, imported only when J* is asked for
    except ImportError as error:
        raise SolverUnavailable(f"J* not computed: CasADi is not installed ({INSTALL}): {error}") from None
    return casadi


@dataclass
class OptimalSettings:
    """How J* is computed (the ``optimal`` config node). Off by default: each solve takes seconds (docs/optimality.md
    gives the paper runs' solve times), against a run of a few.

    Parameters
    ----------
    enabled : bool
        Whether a run computes J* from its x0 (and from ``evaluate.x0``): metrics.json's ``optimal_cost`` and
        ``optimality_gap``; false writes them null, with ``optimal.status`` saying why.
    intervals : int
        Collocation intervals over the horizon (Hermite-Simpson: 2 intervals + 1 points of x and u each).
    grading : float
        The last interval's length over the first's (a geometric grid, in [1, 1e6]; 1 is uniform).
    long_horizon : float | None
        The horizon (s) of the infinite-horizon approximation ``optimal_cost_infinite``, longer than t_final,
        solved on the same number of intervals; null: not computed. Meaningful where the optimal state settles well
        within it.
    tolerance : float
        IPOPT's convergence tolerance (its ``tol``), in [1e-14, 1).
    max_iterations : int
        IPOPT's iteration limit; a solve that reaches it reports its status and no J*.
    """

    enabled: bool = False
    intervals: int = 80
    grading: float = 20.0
    long_horizon: float | None = None
    tolerance: float = 1e-10
    max_iterations: int = 1000

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ConfigError("enabled", "true or false", self.enabled)
        self.intervals = check_count("intervals", self.intervals, maximum=100_000)
        check_gains(positive={"tolerance": self.tolerance})
        if not MIN_TOLERANCE <= self.tolerance < 1:  # below rounding IPOPT would only run to max_iterations
            raise ConfigError("tolerance", f"a tolerance in [{MIN_TOLERANCE:g}, 1)", self.tolerance)
        if isinstance(self.grading, bool) or not isinstance(self.grading, (int, float)) or \
                not 1 <= self.grading <= MAX_GRADING:
            raise ConfigError("grading", f"a ratio in [1, {MAX_GRADING:g}] (1: a uniform grid)", self.grading)
        if self.long_horizon is not None:
            check_gains(positive={"long_horizon": self.long_horizon})
        self.max_iterations = check_count("max_iterations", self.max_iterations, maximum=10 ** 7)


@dataclass
class OptimalSolution:
    """One solve: J*, the optimal trajectory on the collocation points (nodes and centres, in time order), IPOPT's
    status and the wall time of the solve."""

    cost: float | None
    t: np.ndarray  # (K,)
    x: np.ndarray  # (K, n)
    u: np.ndarray  # (K, m)
    status: str
    iterations: int
    solve_time_s: float

    @property
    def ok(self) -> bool:
        return self.cost is not None


def graded_grid(horizon: float, intervals: int, grading: float) -> np.ndarray:
    """The interval lengths (K,) of a geometric grid over [0, horizon], the last ``grading`` times the first."""
    ratio = grading ** (1.0 / max(intervals - 1, 1))
    lengths = ratio ** np.arange(intervals)
    return horizon * lengths / lengths.sum()


class _PointFunction:
    """vec(g(x, theta)) and Q(xbar) at M points, (M, n) -> (M, n*m + 1), and its Jacobian (M, n*m + 1, n), in
    torch."""

    def __init__(self, plant: DriftFreePlant, cost: Cost, x_desired: torch.Tensor, theta: torch.Tensor):
        self.plant, self.cost, self.x_desired, self.theta = plant, cost, x_desired, theta
        self.outputs = plant.n * plant.m + 1
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self.interrupted = False  # a Ctrl-C or SIGTERM came in a callback: solve_optimal raises it once IPOPT stops

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        theta = self.theta.expand(x.shape[0], -1)
        gain = self.plant.vec_gain(x, theta)
        state_cost = self.cost.state_cost(x - self.x_desired, x=x, theta=theta)
        return torch.cat([gain, state_cost[:, None]], dim=1)

    def values(self, points: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self(self._tensor(points)).cpu().numpy()

    def jacobian(self, points: np.ndarray) -> np.ndarray:
        """(M, k, n): IPOPT asks for it at the same points for the objective and the constraints, so the last one
        is kept. Forward mode, one pass per state component: each point's outputs depend on that point only, so a
        tangent of e_c at every point gives column c of every block."""
        if self._last is not None and np.array_equal(self._last[0], points):
            return self._last[1]
        x = self._tensor(points)
        columns = []
        for c in range(x.shape[1]):
            tangent = torch.zeros_like(x)
            tangent[:, c] = 1.0
            with torch.no_grad(), forward_ad.dual_level():  # torch.func's jvp would import torch._dynamo (seconds)
                columns.append(forward_ad.unpack_dual(self(forward_ad.make_dual(x, tangent))).tangent)  # (M, k)
        blocks = torch.stack(columns, dim=-1).cpu().numpy()
        self._last = (points.copy(), blocks)
        return blocks

    def _tensor(self, points: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(points, dtype=self.x_desired.dtype, device=self.x_desired.device)


def _callback(casadi: Any, function: _PointFunction, n: int, count: int) -> Any:
    """A casadi.Callback of ``function`` on ``count`` points, columns of an (n, count) input, with its Jacobian."""
    k = function.outputs
    rows = (np.arange(count)[:, None, None] * k + np.arange(k)[None, None, :]).repeat(n, axis=1)  # (M, n, k)
    cols = (np.arange(count)[:, None, None] * n + np.arange(n)[None, :, None]).repeat(k, axis=2)
    pattern = casadi.Sparsity.triplet(k * count, n * count, rows.ravel().tolist(), cols.ravel().tolist())

    def guarded(compute: Any, sparsity: Any) -> list:
        """[compute()], or NaN once a KeyboardInterrupt has come in a callback: CasADi would take it for a failed
        evaluation and solve on (again from rest), the run ending ok. NaN ends IPOPT's solve at once, quietly."""
        if not function.interrupted:
            try:
                return [compute()]
            except KeyboardInterrupt:
                function.interrupted = True
        return [casadi.DM(sparsity, np.nan)]

    class Jacobian(casadi.Callback):
        def __init__(self, name: str, opts: dict):
            casadi.Callback.__init__(self)
            self.construct(name, opts)

        def get_n_in(self):
            return 2  # the points and the nominal outputs

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return casadi.Sparsity.dense(n, count) if i == 0 else casadi.Sparsity.dense(k, count)

        def get_sparsity_out(self, i):
            return pattern

        def eval(self, arg):
            # CasADi's nonzeros are column-major: point by point, input by input, the k outputs in order
            return guarded(lambda: casadi.DM(pattern, function.jacobian(np.asarray(arg[0]).T)  # (M, k, n)
                                             .transpose(0, 2, 1).ravel()), pattern)

    class Points(casadi.Callback):
        def __init__(self, name: str, opts: dict):
            casadi.Callback.__init__(self)
            self.construct(name, opts)

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return casadi.Sparsity.dense(n, count)

        def get_sparsity_out(self, i):
            return casadi.Sparsity.dense(k, count)

        def eval(self, arg):
            return guarded(lambda: casadi.DM(function.values(np.asarray(arg[0]).T).T),
                           casadi.Sparsity.dense(k, count))

        def has_jacobian(self):
            return True

        # without the pattern CasADi takes every output to depend on every input: a dense constraint Jacobian
        def has_jac_sparsity(self, oind, iind):
            return True

        def get_jac_sparsity(self, oind, iind, symmetric):
            return pattern

        def get_jacobian(self, name, inames, onames, opts):
            self.jacobian_callback = Jacobian(name, opts)  # CasADi does not own a Python callback: keep it alive
            return self.jacobian_callback

    return Points("torch_points", {"enable_fd": False})


def _guess(times: np.ndarray, guess: tuple[np.ndarray, np.ndarray, np.ndarray] | None, x0: np.ndarray,
           m: int) -> tuple[np.ndarray, np.ndarray]:
    """x (K, n) and u (K, m) at ``times``: the guess interpolated (held at its ends), else x0 and u = 0."""
    if guess is None:
        return np.tile(x0, (len(times), 1)), np.zeros((len(times), m))
    t, x, u = guess
    along = lambda values: np.stack([np.interp(times, t, column) for column in values.T], axis=1)  # noqa: E731
    return along(x), along(u)


def _check_problem(plant: DriftFreePlant, cost: Cost, x_desired: object, x0: object, theta: object,
                   horizon: object) -> None:
    """A ConfigError on the argument of :func:`solve_optimal` that does not fit the plant, before CasADi sees it."""
    if not isinstance(plant, DriftFreePlant):
        raise ConfigError("plant", "an aac_torch.plants.DriftFreePlant", type(plant).__name__)
    dtype = plant.theta_true.dtype  # another had torch fail in CasADi's callbacks, and IPOPT return a "solution"
    for name, value, size in [("x_desired", x_desired, plant.n), ("x0", x0, plant.n), ("theta", theta, plant.p)]:
        if not (isinstance(value, torch.Tensor) and value.shape == (size,) and bool(torch.isfinite(value).all())
                and value.dtype == dtype):
            raise ConfigError(name, f"a tensor of {size} finite numbers in the plant's {dtype_name(dtype)}",
                              described(value))
    if tuple(cost.R.shape[-2:]) != (plant.m, plant.m):
        raise ConfigError("cost", f"a cost on the plant's m = {plant.m} inputs (R {plant.m}x{plant.m})",
                          tuple(cost.R.shape))
    if cost.Q is not None and tuple(cost.Q.shape[-2:]) != (plant.n, plant.n):
        raise ConfigError("cost", f"a cost on the plant's n = {plant.n} states (Q {plant.n}x{plant.n})",
                          tuple(cost.Q.shape))
    if cost.R.dtype != dtype:
        raise ConfigError("cost", f"a cost in the plant's {dtype_name(dtype)}", dtype_name(cost.R.dtype))
    check_gains(positive={"horizon": horizon})


def solve_optimal(plant: DriftFreePlant, cost: Cost, x_desired: torch.Tensor, x0: torch.Tensor, theta: torch.Tensor,
                  horizon: float, settings: OptimalSettings | None = None,
                  guess: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> OptimalSolution:
    """J*(x0) over [0, horizon] for the plant with parameters ``theta`` (p,), and its optimal trajectory.

    Parameters
    ----------
    plant, cost : DriftFreePlant, Cost
        g(x, theta) and r = Q(xbar) + u^T R u, evaluated through torch (Q may read x and theta).
    x_desired, x0 : torch.Tensor
        The goal and the start, (n,).
    theta : torch.Tensor
        The plant's parameters, (p,): the true ones of the run.
    horizon : float
        T (s).
    settings : OptimalSettings, optional
        The grid and IPOPT's settings.
    guess : (t (T,), x (T, n), u (T, m)), optional
        IPOPT's starting trajectory (e.g. the learned one), interpolated onto the grid.

    Raises
    ------
    SolverUnavailable
        Where CasADi is not installed.
    """
    _check_problem(plant, cost, x_desired, x0, theta, horizon)
    casadi = casadi_module()
    settings = settings or OptimalSettings()
    n, m, K = plant.n, plant.m, settings.intervals
    lengths = graded_grid(float(horizon), K, settings.grading)
    nodes = np.concatenate([[0.0], np.cumsum(lengths)])
    centres = nodes[:-1] + lengths / 2
    start = x0.detach().cpu().numpy().astype(float)
    function = _PointFunction(plant, cost, x_desired.detach(), theta.detach())
    points = _callback(casadi, function, n, 2 * K + 1)

    opti = casadi.Opti()
    X, Xc = opti.variable(n, K + 1), opti.variable(n, K)
    U, Uc = opti.variable(m, K + 1), opti.variable(m, K)
    out = points(casadi.horzcat(X, Xc))  # (n*m + 1, 2K + 1): vec(g) and Q at the nodes, then the centres
    gain, state_cost = out[:n * m, :], out[n * m, :]
    inputs = casadi.horzcat(U, Uc)
    # xdot = g u = sum_j u_j g[:, j], column j of g being rows j*n ... j*n + n - 1 of vec(g)
    xdot = sum(casadi.repmat(inputs[j, :], n, 1) * gain[j * n:(j + 1) * n, :] for j in range(m))
    f, fc = xdot[:, :K + 1], xdot[:, K + 1:]
    h = casadi.repmat(casadi.DM(lengths).T, n, 1)
    opti.subject_to(X[:, 0] == casadi.DM(start))
    opti.subject_to(Xc == (X[:, :-1] + X[:, 1:]) / 2 + h / 8 * (f[:, :-1] - f[:, 1:]))  # Hermite-Simpson
    opti.subject_to(X[:, 1:] - X[:, :-1] == h / 6 * (f[:, :-1] + 4 * fc + f[:, 1:]))
    weight = cost.R.detach().cpu()
    if weight.ndim == 3:  # one R per run of a batch: this solve is one run's (inside system.for_runs([b]))
        if weight.shape[0] != 1:
            raise ValueError(f"solve_optimal: the cost holds one R per run {tuple(weight.shape)}; solve one run's, "
                             "inside system.for_runs([b])")
        weight = weight[0]
    R = casadi.DM(weight.numpy())
    running = state_cost + casadi.sum1(inputs * casadi.mtimes(R, inputs))  # r at every point
    r, rc = running[:K + 1], running[K + 1:]
    opti.minimize(casadi.sum2(casadi.DM(lengths).T / 6 * (r[:-1] + 4 * rc + r[1:])))  # Simpson's rule
    x_nodes, u_nodes = _guess(nodes, guess, start, m)
    x_centres, u_centres = _guess(centres, guess, start, m)
    opti.set_initial(X, x_nodes.T)
    opti.set_initial(Xc, x_centres.T)
    opti.set_initial(U, u_nodes.T)
    opti.set_initial(Uc, u_centres.T)
    # quiet: the NaN that ends an interrupted solve is no fault to report (a failed solve's status is recorded)
    opti.solver("ipopt", {"print_time": False, "show_eval_warnings": False},
                {"print_level": 0, "sb": "yes", "hessian_approximation": "limited-memory",
                 "tol": settings.tolerance, "max_iter": settings.max_iterations})
    began = time.perf_counter()
    # a signal waits for the solve's end, and meanwhile the callbacks end it (a KeyboardInterrupt raised inside
    # CasADi, in its Python glue as much as in the callbacks, became a failed evaluation, and the run ended ok)
    with held_interrupts(noted=lambda: setattr(function, "interrupted", True)):
        try:
            solution = opti.solve()
            read, ok = solution.value, True
        except RuntimeError:  # IPOPT did not converge: its status says how
            read, ok = opti.debug.value, False
    if function.interrupted:  # a Ctrl-C raised in a callback: the run records it (status interrupted, exit 130)
        raise KeyboardInterrupt
    elapsed = time.perf_counter() - began
    stats = opti.stats()
    status = str(stats.get("return_status", "unknown"))
    ok = ok and status in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
    order = np.argsort(np.concatenate([nodes, centres]), kind="stable")
    x = np.concatenate([np.atleast_2d(read(X)).reshape(n, K + 1), np.atleast_2d(read(Xc)).reshape(n, K)], axis=1)
    u = np.concatenate([np.atleast_2d(read(U)).reshape(m, K + 1), np.atleast_2d(read(Uc)).reshape(m, K)], axis=1)
    return OptimalSolution(cost=float(read(opti.f)) if ok else None, t=np.concatenate([nodes, centres])[order],
                           x=x.T[order], u=u.T[order], status=status, iterations=int(stats.get("iter_count", 0)),
                           solve_time_s=elapsed)
