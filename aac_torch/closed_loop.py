"""The closed loop of the paper: plant, critic, actor and CL estimator as one continuous-time system."""

from __future__ import annotations

import collections
import inspect
import math
from contextlib import ExitStack, contextmanager
from typing import Iterator, NamedTuple

import torch
from torch import nn

from aac_torch.bases.base import Basis
from aac_torch.config_values import as_numbers
from aac_torch.errors import ConfigError, dtype_name, one_line
from aac_torch.learning.actor import Actor
from aac_torch.learning.cost import Cost, QuadraticCost
from aac_torch.learning.critic import Critic
from aac_torch.learning.estimator import ConcurrentLearningEstimator
from aac_torch.learning.extrapolation import BellmanExtrapolation, PointSignals
from aac_torch.learning.history_stack import HistoryStack, StackRows
from aac_torch.learning.projection import project_ball
from aac_torch.module_parts import Part
from aac_torch.per_run import PerRunSettings
from aac_torch.perturbations import Actuator, Disturbance, Signal
from aac_torch.plants.base import DriftFreePlant
from aac_torch.probing import Probe, probed


# rows x points evaluated at once when the extrapolation's signals are sampled
POINT_ROWS = 2 ** 16


class State(NamedTuple):
    """The ODE state, every entry batch first."""

    x: torch.Tensor  # (B, n) plant state
    Wc: torch.Tensor  # (B, N) critic weights
    Wa: torch.Tensor  # (B, N) actor weights
    Gamma: torch.Tensor  # (B, N, N) critic gain matrix
    theta_hat: torch.Tensor  # (B, p) parameter estimate
    J: torch.Tensor  # (B,) running cost integral of r(xbar, u) over the applied control
    hidden: torch.Tensor  # (B, plant.hidden_dim) true state only the simulated plant sees; usually empty


class Signals(NamedTuple):
    """Everything the laws compute at one instant, for the rates and for logging."""

    xbar: torch.Tensor  # as the controller measures it: y - x_d
    u_hat: torch.Tensor
    u: torch.Tensor  # applied: u_hat + probe, through the actuator
    xdot: torch.Tensor | None  # None where not asked for (``dynamics``; the samples do not read it)
    value: torch.Tensor | None  # V_hat = Wc^T phi; None where not asked for (the rates do not read it)
    delta: torch.Tensor
    w: torch.Tensor
    phi_gain: torch.Tensor
    regressor: torch.Tensor
    value_gradient: torch.Tensor | None  # phi'^T Wc; None without ``dynamics``
    true_xbar: torch.Tensor  # x - x_d, the true regulation error (xbar without measurement noise)
    measured: torch.Tensor  # y = x + n(t), the state the controller sees
    disturbance: torch.Tensor | None  # d(t) on the plant's input or state, None without one
    hidden_rate: torch.Tensor | None  # d/dt of the plant's hidden true state; None without ``dynamics``
    state_cost: torch.Tensor | None = None  # Q(xbar) of the Bellman error where J's running cost may reuse it


def on_grid(t: float, step: float) -> bool:
    """Whether t is a whole multiple of step, to 1e-9 of a step and at most 1e-9 in t's own units: relative to a
    step of 1e300 every time of a run is within 1e-9 of zero, and a sampled-data controller with that period
    sampled at every segment instead of once."""
    return abs(t - round(t / step) * step) < 1e-9 * min(step, 1.0)


def check_sample_period(period: object, dt_stack: float, stencil_span: float) -> float | None:
    """``period`` as a sampled-data controller's sampling period, or None (continuous-time control); a ConfigError
    on ``sample_period`` unless it is positive and finite, divides ``dt_stack`` or is a whole multiple of it (its
    instants fall on segment boundaries) and is longer than the derivative stencil's span (which must lie within
    one sampling interval)."""
    if period is None:
        return None
    number = float(period) if isinstance(period, (int, float)) and not isinstance(period, bool) else math.nan
    ratio = dt_stack / number if 0 < number < math.inf else math.nan
    whole = math.isfinite(ratio) and (on_grid(ratio, 1.0) if ratio >= 1 else on_grid(1.0 / ratio, 1.0))
    if not (0 < number < math.inf and whole and number > stencil_span):
        raise ConfigError("sample_period", f"null or a period in s that divides estimator.dt_stack = {dt_stack:g} "
                          f"or is a multiple of it, longer than the derivative stencil's {stencil_span:g} s",
                          period)
    return number


def _check_parts(plant: DriftFreePlant, basis: Basis, cost: Cost, critic: Critic, actor: Actor,
                 estimator: ConcurrentLearningEstimator, x_desired: object) -> torch.Tensor:
    """That the loop's parts fit one another, by their sizes (nothing is evaluated): a ConfigError on the loop's
    argument that does not, for a loop put together by hand (the builder has checked each part on its config key).
    Returns ``x_desired`` as a tensor of the plant's n."""
    for name, part, kind in [("plant", plant, DriftFreePlant), ("basis", basis, Basis), ("cost", cost, Cost),
                             ("critic", critic, Critic), ("actor", actor, Actor),
                             ("estimator", estimator, ConcurrentLearningEstimator)]:
        if not isinstance(part, kind):
            raise ConfigError(name, f"an instance of {kind.__module__}.{kind.__name__}", type(part).__name__)
    try:
        plant.check_sizes()
        basis.check_contract(plant.n)
    except ConfigError as error:
        raise error.within("plant" if error.key in ("n", "m", "p", "hidden_dim", "theta_true") else "basis") from None
    n, m, features = plant.n, plant.m, basis.n_features
    for name, part in [("critic", critic), ("actor", actor)]:
        if part.basis.n_features != features or part.basis.n_inputs != n:
            raise ConfigError(f"{name}.basis", f"the loop's basis, {features} features of {n} inputs",
                              f"{part.basis.n_features} features of {part.basis.n_inputs} inputs")
    if estimator.p != plant.p:
        raise ConfigError("estimator.n_params", f"the plant's p = {plant.p}", estimator.p)
    # a float32 critic in a float64 loop failed in torch at the first step. The loop's dtype is its parts' most
    # common one (the basis, shared, is checked as the basis; a plant alone in another is named by
    # check_initial_states, on its true parameters)
    kinds = {name: {buffer.dtype for buffer in part.buffers(recurse=recurse) if buffer.is_floating_point()}
             for name, part, recurse in [("cost", cost, True), ("critic", critic, False), ("actor", actor, False),
                                         ("estimator", estimator, True)]}
    counts = collections.Counter(dtype for found in kinds.values() for dtype in found)
    counts[plant.theta_true.dtype] += 1
    dtype = counts.most_common(1)[0][0]
    for name, found in kinds.items():
        if found - {dtype}:
            raise ConfigError(name, f"a part in the loop's dtype, {dtype_name(dtype)}",
                              dtype_name(next(iter(found - {dtype}))))
    sizes = [("cost.R", cost.R, "m", m), ("actor.R", actor.control_matrix, "m", m)]
    if cost.Q is not None:
        sizes.append(("cost.Q", cost.Q, "n", n))
    for key, matrix, letter, size in sizes:
        if tuple(matrix.shape[-2:]) != (size, size):
            raise ConfigError(key, f"a {size}x{size} matrix (the plant's {letter} = {size})", tuple(matrix.shape[-2:]))
    goal = as_numbers(x_desired, plant.theta_true.dtype)
    if goal is None or goal.shape != (n,) or not bool(torch.isfinite(goal).all()):
        raise ConfigError("x_desired", f"a finite goal state of the plant's n = {n} numbers", x_desired)
    return goal


def check_probe(probe: nn.Module, x0: torch.Tensor, m: int, key: str) -> None:
    """The probe evaluated at t = 0 for the rows of ``x0`` (B, n), as the solver calls it (a 0-d t) and as the
    sampling does (one time per row, (rows,) for rows = B or a multiple of it): each must give a finite (rows, m).
    A ConfigError on ``key`` otherwise; one the probe raises itself goes on ``key.<its key>``."""
    batch = x0.shape[0]
    # a (rows,) t against a (rows, m) result broadcasts without an error where rows == m: 2 B rows then, as the
    # sampling's run-major rows of two instants of each run
    rows = 2 * batch if batch == m else batch
    expected = "forward(t, batch_size, m) for a 0-d t and for one time per row (batch_size,), each giving a finite " \
               "(batch_size, m)"
    with torch.no_grad():
        for t in (x0.new_zeros(()), x0.new_zeros(rows)):
            size = batch if t.ndim == 0 else rows
            at = f"a 0-d t, batch_size = {size}" if t.ndim == 0 else f"t of shape ({rows},)"
            try:
                value = probe(t, size, m)
            except ConfigError as error:
                raise error.within(key) from None
            except Exception as error:  # noqa: BLE001 - a user's probe failing on its contract is a config problem
                raise ConfigError(key, expected, f"at {at}: {one_line(error)}") from None
            check_output(value, (size, m), key, expected, f"at {at}: ")


def check_output(value: object, shape: tuple[int, ...], key: str, expected: str, where: str = "") -> None:
    """A ConfigError on ``key`` unless ``value`` (what a probe or a policy gave) is a finite tensor of ``shape``;
    ``where`` prefixes what it got (the probe's t)."""
    if not isinstance(value, torch.Tensor):
        raise ConfigError(key, expected, f"{where}{type(value).__name__}")
    if tuple(value.shape) != shape:
        raise ConfigError(key, expected, f"{where}{tuple(value.shape)}, not {shape}" if where else tuple(value.shape))
    if not bool(torch.isfinite(value).all()):
        raise ConfigError(key, expected, f"{where}non-finite values")


class Held(NamedTuple):
    """What a sampled-data controller holds between two sampling instants (zero-order hold), (R, ...) each."""

    y: torch.Tensor  # the state measured at the last sampling instant
    u: torch.Tensor  # the control applied since (probe included, through the actuator)

    def rows(self, runs: torch.Tensor) -> Held:
        """The held values of the runs ``runs`` (R,)."""
        return Held(self.y[runs], self.u[runs])


class Policy(nn.Module):
    """A fixed feedback law that replaces the actor (a baseline): forward(t, x, xbar, hidden, plant) -> u (B, m).

    ``hidden`` is the plant's hidden true state, for baselines granted the truth (e.g. true depths).
    """

    def forward(self, t: torch.Tensor, x: torch.Tensor, xbar: torch.Tensor, hidden: torch.Tensor,
                plant: DriftFreePlant) -> torch.Tensor:
        raise NotImplementedError


class ClosedLoop(nn.Module):
    """dx/dt of State (:meth:`rates`). The history stack is discrete state held by the run beside it (simulation.py's
    :class:`~aac_torch.simulation.RunState`), changed only between solver calls and passed to :meth:`rates`.

    With a ``policy`` the loop runs that baseline instead of the actor, and the critic, actor and estimator laws are
    frozen, so a baseline is measured on the same plant, cost, probing and outputs. With an ``extrapolation`` the
    critic and actor weights follow its laws (Bellman-error extrapolation) instead of the critic's and the actor's
    own; the critic and actor still give V_hat, u_hat, the initial weights, Gamma(0) and the projection bounds.

    The perturbations of aac_torch/perturbations.py, each None by default (the paper's ideal world): a
    ``disturbance`` on the plant's input or state, ``measurement`` noise n(t) on what the controller, critic,
    estimator and stack see (y = x + n), and an ``actuator`` that bounds the applied control, which the plant, the
    cost J and the stack see. J is the cost of the true error x - x_d.

    With a ``sample_period`` T the controller is sampled-data: at every t_k = k T it measures y_k and applies
    u_k = sat(u_hat(y_k) + probe(t_k)), held until t_{k+1} (:class:`Held`, which the run holds and passes to
    :meth:`rates`); the learning laws see y_k and u_k, the plant runs in continuous time.
    """

    # the parts the right-hand side reads at every evaluation, found on the class (aac_torch/module_parts.py)
    plant, basis, cost, critic, actor, estimator, probe = Part(), Part(), Part(), Part(), Part(), Part(), Part()
    policy, extrapolation, disturbance, measurement, actuator = Part(), Part(), Part(), Part(), Part()
    x_desired = Part()

    def __init__(self, plant: DriftFreePlant, basis: Basis, cost: QuadraticCost, critic: Critic, actor: Actor,
                 estimator: ConcurrentLearningEstimator, probe: Probe, x_desired: torch.Tensor,
                 policy: Policy | None = None, extrapolation: BellmanExtrapolation | None = None,
                 disturbance: Disturbance | None = None, measurement: Signal | None = None,
                 actuator: Actuator | None = None, sample_period: float | None = None):
        super().__init__()
        x_desired = _check_parts(plant, basis, cost, critic, actor, estimator, x_desired)
        self.plant, self.basis, self.cost = plant, basis, cost
        self.critic, self.actor, self.estimator, self.probe = critic, actor, estimator, probe
        self.policy, self.extrapolation = policy, extrapolation
        self.disturbance, self.measurement, self.actuator = disturbance, measurement, actuator
        span = max(estimator.sample_offsets()) - min(estimator.sample_offsets())
        self.sample_period = check_sample_period(sample_period, estimator.dt_stack, span)
        self.register_buffer("x_desired", x_desired)
        # y0(x) once per evaluation for g(x, theta_hat) and the true g, where the plant's true_derivative takes it
        self._shares_offset = plant.has_offset and "offset" in inspect.signature(plant.true_derivative).parameters
        # r = Q(xbar) + u^T R u in its two parts, Q(xbar) once for the Bellman error and J, unless the cost has its
        # own forward (or hooks on it)
        self._splits_cost = type(cost).forward is Cost.forward and not (cost._forward_hooks or
                                                                         cost._forward_pre_hooks)

    @contextmanager
    def for_runs(self, runs: torch.Tensor) -> Iterator[ClosedLoop]:
        """Inside the block the loop is that of the runs ``runs`` (R,) of its batch: the plant's per-run true
        parameters, the per-run signals (noise realisations) and the laws' per-run settings are theirs, for a solver
        that steps only those rows."""
        with ExitStack() as stack:
            stack.enter_context(self.plant.for_runs(runs))
            for module in (self.critic, self.actor, self.estimator, self.probe, self.extrapolation, self.cost,
                           getattr(self.cost, "state_function", None), self.actuator):
                if isinstance(module, PerRunSettings):  # gains and bounds of a sweep batched into one run
                    stack.enter_context(module.for_runs(runs))
            for signal in (self.measurement, None if self.disturbance is None else self.disturbance.signal):
                if signal is not None:
                    stack.enter_context(signal.for_runs(runs))
            yield self

    def measured(self, t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """y = x + n(t), what the controller sees of the rows x (R, n) at t (0-d or (R,))."""
        return x if self.measurement is None else x + self.measurement(t, x.shape[0])

    def plant_rate(self, t: torch.Tensor, x: torch.Tensor, u: torch.Tensor, hidden: torch.Tensor,
                   regressor: torch.Tensor | None = None,
                   offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(xdot, the hidden state's rate, d(t)) of the true plant under the applied u and the disturbance;
        ``regressor`` is Y(x) and ``offset`` y0(x) at the true state where the caller has them."""
        d = None if self.disturbance is None else self.disturbance(t, x.shape[0])
        if d is not None and self.disturbance.channel == "input":
            u = u + d
        if offset is None:
            xdot = self.plant.true_derivative(t, x, u, hidden, regressor)
        else:
            xdot = self.plant.true_derivative(t, x, u, hidden, regressor, offset)
        if d is not None and self.disturbance.channel == "state":
            xdot = xdot + d
        return xdot, self.plant.hidden_derivative(t, x, u, hidden), d

    @property
    def state_size(self) -> int:
        """Numbers in one run's ODE state: x, Wc, Wa, Gamma, theta_hat, J and the plant's hidden state."""
        n_features = self.basis.n_features
        return self.plant.n + 2 * n_features + n_features ** 2 + self.plant.p + 1 + self.plant.hidden_dim

    def check_initial_states(self, x0: object) -> None:
        """A ConfigError on ``x0`` unless it is initial states (B, n), B >= 1, finite, in the loop's dtype and on its
        device, and one per run of the plant's true parameters where those are per run; then the plant's and the
        basis's contracts evaluated at two states near the goal, on the part that breaks one, and the probe's at
        t = 0 on the B rows: what :func:`~aac_torch.simulate` checks before the first step."""
        n, goal = self.plant.n, self.x_desired
        if not isinstance(x0, torch.Tensor) or x0.ndim != 2 or x0.shape[0] < 1 or x0.shape[1] != n:
            raise ConfigError("x0", f"a tensor of initial states (B, n = {n}), B >= 1",
                              tuple(x0.shape) if isinstance(x0, torch.Tensor) else type(x0).__name__)
        theta = self.plant.theta_true
        # the goal is read in theta_true's dtype: true parameters set in another than the rest of the loop's (its
        # cost's) would otherwise be blamed on x0
        if theta.dtype != x0.dtype and x0.dtype == self.cost.R.dtype:
            raise ConfigError("plant.theta_true", f"true parameters in {dtype_name(x0.dtype)}, the dtype of x0 and of "
                              "the rest of the loop", dtype_name(theta.dtype))
        if x0.dtype != goal.dtype or x0.device != goal.device:
            raise ConfigError("x0", f"initial states of the loop's dtype and device, {goal.dtype} on {goal.device}",
                              f"{x0.dtype} on {x0.device}")
        if not bool(torch.isfinite(x0).all()):
            raise ConfigError("x0", "finite initial states", x0[~torch.isfinite(x0).all(dim=1)][:3])
        if theta.ndim == 2 and theta.shape[0] not in (1, x0.shape[0]):
            raise ConfigError("plant.theta_true", f"(p,) or one row per run, (B = {x0.shape[0]}, p)",
                              tuple(theta.shape))
        # near the goal (where any plant of the loop is defined), two rows: a method that drops the batch shows; at
        # x0 itself a run that starts far out (a batch spread of 1e300) would fail here instead of diverging
        rows = torch.stack([goal, goal + 1e-2])
        try:
            self.plant.check_contract(rows, at="the goal x_d and x_d + 0.01")
        except ConfigError as error:
            raise error.within("plant") from None
        try:
            self.basis.check_contract(n, rows - goal)
        except ConfigError as error:
            raise error.within("basis") from None
        check_probe(self.probe, x0, self.plant.m, "probe")

    def initial_state(self, x0: torch.Tensor) -> State:
        """The ODE state at t = 0 of runs starting at x0 (B, n)."""
        batch = x0.shape[0]
        wc, gamma = self.critic.initial_state(batch)
        return State(x0, wc, self.actor.initial_state(batch), gamma, self.estimator.initial_state(batch),
                     x0.new_zeros(batch), self.plant.initial_hidden(x0))

    def signals(self, t: torch.Tensor, state: State, held: Held | None = None, value: bool = True,
                dynamics: bool = True) -> Signals:
        """The laws' quantities at time t: a 0-d tensor for every row, or one time per row (R,) where the rows are
        several instants of the runs (the vectorised sampling); nothing here reads the history stack. With ``held``
        (a sampled-data controller) the laws see its measurement and the plant gets its control. ``value``: V_hat
        too, and so phi (only phi' otherwise). ``dynamics``: the true plant's rates and phi'^T Wc too, which only
        the rates read (None otherwise: the samples, a fifth of a 256-run IBVS batch's time, need neither)."""
        x, wc = state.x, state.Wc
        y = self.measured(t, x) if held is None else held.y
        xbar = y - self.x_desired
        phi, jacobian = self.basis.features_and_jacobian(xbar) if value else (None, self.basis.jacobian(xbar))
        regressor = self.plant.regressor(y)
        offset = self.plant.regressor_offset(y) if self._shares_offset else None
        policy = None if self.policy is None else self.policy(t, y, xbar, state.hidden, self.plant)
        phi_gain, u_hat, w, delta, state_cost = self._bellman(y, xbar, jacobian, wc, state.Wa, state.theta_hat,
                                                              regressor, policy, offset)
        if held is not None:
            u = held.u
        else:
            u = probed(u_hat, self.probe, t)
            if self.actuator is not None:
                u = self.actuator(u)
        if dynamics:
            value_gradient = torch.bmm(wc.unsqueeze(1), jacobian).squeeze(1)  # phi'^T Wc: (B, n)
            # Y(y) and y0(y) are the true plant's only where the controller sees the state itself: not a noisy
            # measurement, nor a sampled-data controller's held sample
            xdot, hidden_rate, d = self.plant_rate(t, x, u, state.hidden, regressor if y is x else None,
                                                   offset if y is x else None)
        else:
            value_gradient = xdot = hidden_rate = None
            d = None if self.disturbance is None else self.disturbance(t, x.shape[0])
        value = None if phi is None else self.critic.value(wc, phi)
        return Signals(xbar=xbar, u_hat=u_hat, u=u, xdot=xdot, value=value, delta=delta, w=w,
                       phi_gain=phi_gain, regressor=regressor, value_gradient=value_gradient,
                       true_xbar=xbar if y is x else x - self.x_desired, measured=y, disturbance=d,
                       hidden_rate=hidden_rate, state_cost=state_cost if y is x else None)

    def _bellman(self, x: torch.Tensor, xbar: torch.Tensor, jacobian: torch.Tensor, wc: torch.Tensor,
                 wa: torch.Tensor, theta_hat: torch.Tensor, regressor: torch.Tensor | None = None,
                 u_hat: torch.Tensor | None = None, offset: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """(phi' g(x, theta_hat) (R, N, m), u_hat (R, m), w (R, N), delta (R,), Q(xbar) (R,) or None) at the rows x,
        for the actor's control or the given one; ``regressor`` Y(x) and ``offset`` y0(x) where the caller has them."""
        phi_gain = torch.bmm(jacobian, self.plant.gain(x, theta_hat, regressor, offset))  # phi' g(x, theta_hat)
        if u_hat is None:
            u_hat = self.actor.control(wa, phi_gain)
        w = torch.bmm(phi_gain, u_hat.unsqueeze(2)).squeeze(2)  # w = phi' g(x, theta_hat) u_hat (eq:w)
        if not self._splits_cost:
            running = self.cost(xbar, u_hat, x=x, theta=self._true_theta(x))
            return phi_gain, u_hat, w, self.critic.bellman_error(wc, w, running), None
        state_cost = self.cost.state_cost(xbar, x=x, theta=self._true_theta(x))  # Cost.forward's two parts
        return phi_gain, u_hat, w, self.critic.bellman_error(wc, w, state_cost + self.cost.control_cost(u_hat)), \
            state_cost

    def _true_theta(self, x: torch.Tensor) -> torch.Tensor | None:
        """Each row's true theta, for a state cost that reads it (None for one that does not)."""
        return self.plant.theta_rows(x.shape[0]) if "theta" in self.cost.sees_plant else None

    def point_signals(self, state: State) -> PointSignals:
        """omega_k and delta_k at the extrapolation points of every row (R, N_points, ...), each with the row's own
        Wc, Wa and theta_hat and the actor's control there (Bellman-error extrapolation)."""
        points = self.extrapolation.points(state.x, self.x_desired)  # (R, K, n)
        rows, count = points.shape[:2]
        x = points.reshape(rows * count, self.plant.n)
        jacobian = self.basis.jacobian(x - self.x_desired)
        per_point = [part.repeat_interleave(count, dim=0) for part in (state.Wc, state.Wa, state.theta_hat)]
        _, _, omega, delta, _ = self._bellman(x, x - self.x_desired, jacobian, *per_point)
        return PointSignals(omega.reshape(rows, count, -1), delta.reshape(rows, count))

    def extrapolation_signals(self, state: State) -> dict[str, torch.Tensor]:
        """What the extrapolation gives at every row, for logging: ``extrapolated_bellman_error``, the mean of
        |delta_k| over the points, and ``extrapolation_excitation``, lambda_min((1/N) sum_k omega_k omega_k^T) (R,)
        each; nothing without an extrapolation. Gamma is not read (the samples leave it out)."""
        if self.extrapolation is None:
            return {}
        # in chunks of rows: the samples of a whole segment of a big batch, times the points, would not fit at once
        rows = max(1, POINT_ROWS // self.extrapolation.points.count)
        chunks = []
        for start in range(0, state.x.shape[0], rows):
            points = self.point_signals(State(*(None if part is None else part[start:start + rows] for part in state)))
            chunks.append((points.delta.abs().mean(dim=-1), self.extrapolation.excitation(points)))
        mean_error, excitation = (torch.cat(parts) for parts in zip(*chunks))
        return {"extrapolated_bellman_error": mean_error, "extrapolation_excitation": excitation}

    def new_stack(self, batch_size: int) -> HistoryStack:
        """An empty history stack for B runs: the run's discrete state, which :meth:`rates` reads."""
        return self.estimator.new_stack(batch_size, self.plant.n)

    def hold(self, t: torch.Tensor, state: State) -> Held:
        """What a sampled-data controller measures and applies at the sampling instant t, for every row."""
        s = self.signals(t, state, value=False, dynamics=False)
        return Held(s.measured, s.u)

    def rates(self, t: torch.Tensor, state: State, stack: HistoryStack | StackRows,
              held: Held | None = None) -> tuple[torch.Tensor, ...]:
        """d/dt of every State entry, for every row: a pure function of the time, the state and the history stack
        (its sums for these rows) and, for a sampled-data controller, what it holds; both change only between solver
        calls."""
        s = self.signals(t, state, held, value=False)
        hidden_rate = s.hidden_rate
        if s.state_cost is None:
            cost_rate = self.cost(s.true_xbar, s.u, x=state.x, theta=self._true_theta(state.x))
        else:  # J's running cost at the Bellman error's xbar, x and theta: its Q(xbar)
            cost_rate = s.state_cost + self.cost.control_cost(s.u)
        if self.policy is not None:
            frozen = [torch.zeros_like(part) for part in (state.Wc, state.Wa, state.Gamma, state.theta_hat)]
            return (s.xdot, *frozen, cost_rate, hidden_rate)
        if self.extrapolation is None:
            wc_rate, gamma_rate = self.critic.rates(state.Wc, state.Gamma, s.w, s.delta)
            wa_rate = self.actor.rate(state.Wa, state.Wc, s.phi_gain, s.w, s.delta)
        else:
            wc_rate, gamma_rate, wa_rate = self.extrapolation.rates(state.Wc, state.Wa, state.Gamma, s.w, s.delta,
                                                                    self.point_signals(state._replace(x=s.measured)))
            wc_rate = project_ball(state.Wc, wc_rate, self.critic.per_row("weight_bound", state.Wc))
            wa_rate = project_ball(state.Wa, wa_rate, self.actor.per_row("weight_bound", state.Wa))
        theta_rate = self.estimator.rate(state.theta_hat, s.regressor, s.u_hat, s.value_gradient, stack)
        return s.xdot, wc_rate, wa_rate, gamma_rate, theta_rate, cost_rate, hidden_rate

    def candidate(self, t: torch.Tensor, states: State,
                  held: Held | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The point each run offers the history stack at time t (0-d): (calY (B, n, p), xdot - drift (B, n)), from
        the states sampled at ``estimator.sample_offsets()`` (stacked along a leading axis, one entry per offset).

        The regressor is built from the control actually applied (probe included), as a real plant records it.
        """
        offsets = self.estimator.sample_offsets()
        at = offsets.index(0.0)
        centre = State(*(None if part is None else part[at] for part in states))  # Gamma may be left out: unread
        parametrisation = None, None  # Y(y), y0(y) where the control's g built them at the sensor's sample y
        if self.estimator.stencil is None:  # the true derivative: an ideal sensor, noise-free
            s = self.signals(t, centre, held, value=False)
            xdot, measured_now, u = s.xdot, s.measured, s.u
        else:  # from the states as measured at the stencil's instants; of the laws only the control is needed
            measured_now, u, parametrisation = self._applied(t, centre, held)
            measured = torch.stack([self.measured(t + offset, x) for offset, x in zip(offsets, states.x)])
            xdot = self.estimator.stencil.estimate(measured, self.estimator.derivative_step)
        # the sensor's sample at the recording time (a sampled-data controller holds an older one)
        y = measured_now if held is None else self.measured(t, centre.x)
        regressor, drift = self.plant.lip_regressor(y, u, *parametrisation)
        return regressor, xdot - drift

    def applied(self, t: torch.Tensor, state: State, held: Held | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(y, u) of :meth:`signals` alone: what the controller measures and the control applied (u_hat + probe
        through the actuator, or what a sampled-data controller holds), without the Bellman error, the value and
        the plant's rate, which the stack's candidate does not read."""
        return self._applied(t, state, held)[:2]

    def _applied(self, t: torch.Tensor, state: State,
                 held: Held | None = None) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor | None, ...]]:
        """:meth:`applied`, and (Y(y), y0(y)) where it built them (None each where not)."""
        if held is not None:
            return held.y, held.u, (None, None)
        y = self.measured(t, state.x)
        xbar = y - self.x_desired
        parametrisation = None, None
        if self.policy is not None:
            u_hat = self.policy(t, y, xbar, state.hidden, self.plant)
        else:
            jacobian = self.basis.jacobian(xbar)
            offset = self.plant.regressor_offset(y) if self.plant.has_offset else None
            parametrisation = self.plant.regressor(y), offset
            phi_gain = torch.bmm(jacobian, self.plant.gain(y, state.theta_hat, *parametrisation))  # _bellman's
            u_hat = self.actor.control(state.Wa, phi_gain)
        u = probed(u_hat, self.probe, t)
        return y, u if self.actuator is None else self.actuator(u), parametrisation
