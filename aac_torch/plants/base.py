"""The plant API: drift-free systems whose input gain is linear in unknown parameters.

    xdot = g(x, theta) u,        vec(g) = Y(x) theta + y0(x)        (eq:SystemModel)

vec is the column-major vectorisation of the paper, so with calY = (u^T kron I_n) Y(x)

    xdot = calY theta + (u^T kron I_n) y0(x)                         (eq:SystemLIPForm)

Every tensor carries a leading batch dimension B.
"""

from __future__ import annotations

import inspect
import operator
from contextlib import contextmanager, nullcontext
from typing import Callable, Iterator, Sequence

import torch
from torch import nn

from aac_torch.errors import ConfigError, dtype_name, one_line
from aac_torch.module_parts import Part
from aac_torch.per_run import run_rows, settings_for_runs


class DriftFreePlant(nn.Module):
    """Base class of every plant.

    A subclass sets the sizes ``n`` (states), ``m`` (inputs), ``p`` (parameters), registers the true parameters with
    :meth:`set_theta_true` and implements :meth:`regressor`. It may override :meth:`regressor_offset` (the theta-free
    part of vec(g), zero by default) and :meth:`true_derivative` (the model that moves the simulated plant, by default
    ``g(x, theta_true) u``).

    A truer model than the controller's may carry a hidden state of ``hidden_dim`` entries that only the simulation
    sees (e.g. the depths of image points): it sets :meth:`initial_hidden`, :meth:`hidden_derivative` and reports the
    instantaneous truth with :meth:`true_parameters`.
    """

    hidden_dim: int = 0
    theta_true = Part()  # read at every evaluation (aac_torch/module_parts.py)

    n: int
    m: int
    p: int
    # Names (mathtext without the $, e.g. r"\psi" or "x_1") and units (e.g. "m", "rad/s"; None or "" for none) of
    # the states, inputs and parameters, for figure labels and logs. Empty: x_i, u_i, theta_i, drawn without units.
    state_names: Sequence[str] = ()
    input_names: Sequence[str] = ()
    param_names: Sequence[str] = ()
    state_units: Sequence[str | None] = ()
    input_units: Sequence[str | None] = ()
    param_units: Sequence[str | None] = ()

    theta_true: torch.Tensor

    def __init__(self, n: int, m: int, p: int):
        super().__init__()
        self.n, self.m, self.p = n, m, p

    # --- the contract, checked once when an experiment is built -----------------------------------------------
    def check_sizes(self) -> None:
        """Raise a ConfigError unless n, m, p are positive integers, hidden_dim a non-negative one and theta_true
        is set, (p,) or (B, p) and finite: what the builder needs before it sizes the cost, the estimator and x0.
        Any integral type is accepted (a NumPy integer) and kept as a Python int; a bool is not. Each error is on
        the name of the attribute or method that breaks the contract."""
        for name, what in [("n", "states"), ("m", "inputs"), ("p", "parameters")]:
            given = getattr(self, name, None)
            value = _integer(given)
            if value is None or value < 1:
                raise ConfigError(name, f"a positive integer, the number of {what} (set by __init__(n, m, p))",
                                  given)
            if type(given) is not int:  # a NumPy integer as a Python int, which the size checks downstream expect
                setattr(self, name, value)
        hidden_dim = _integer(self.hidden_dim)
        if hidden_dim is None or hidden_dim < 0:
            raise ConfigError("hidden_dim", "a non-negative integer", self.hidden_dim)
        if type(self.hidden_dim) is not int:
            self.hidden_dim = hidden_dim
        theta = getattr(self, "theta_true", None)
        if not isinstance(theta, torch.Tensor):
            raise ConfigError("theta_true", f"the true parameters, ({self.p},), set with set_theta_true(...)",
                              None if theta is None else type(theta).__name__)
        if theta.ndim not in (1, 2) or theta.shape[-1:] != (self.p,):
            raise ConfigError("theta_true", f"({self.p},) or (B, {self.p}) true parameters (p = {self.p})",
                              tuple(theta.shape))
        if not bool(torch.isfinite(theta).all()):
            raise ConfigError("theta_true", "finite true parameters", theta if theta.ndim == 1 else
                              theta[~torch.isfinite(theta).all(dim=1)][:3])

    def check_contract(self, x0: torch.Tensor, at: str = "x0") -> None:
        """:meth:`check_sizes`, then the parametrisation evaluated once at the states ``x0`` (B, n), which the
        messages call ``at``: Y(x) (B, n*m, p), y0(x) (B, n*m), the hidden state (B, hidden_dim), the true
        derivative (B, n), called as the closed loop calls it, and the hidden state's rate (B, hidden_dim), each of
        that shape, finite and in x0's dtype and on its device; B > 1 rows catch a method that drops or fixes the
        batch dimension. Per-run true parameters of another batch size are those of runs 0, 1, ... for the rows.
        Raises a ConfigError on the name of the method that breaks it, with what it returned (or raised)."""
        self.check_sizes()
        batch, n, m, p = x0.shape[0], self.n, self.m, self.p
        theta = self.theta_true
        if theta.dtype != x0.dtype or theta.device != x0.device:
            raise ConfigError("theta_true", f"true parameters in {dtype_name(x0.dtype)} on {x0.device} (the run's "
                              "dtype and device), set with set_theta_true(...)",
                              f"{dtype_name(theta.dtype)} on {theta.device}")
        # per-run parameters of any batch size: the rows are runs 0, 1, ..., as a batch of that size would give them
        runs = torch.arange(batch, device=theta.device) % theta.shape[0] if theta.ndim == 2 else None
        with torch.no_grad(), nullcontext() if runs is None else self.for_runs(runs):
            hidden = evaluated(self.initial_hidden, (x0,), "initial_hidden", (batch, self.hidden_dim),
                               "(B, hidden_dim)", x0, at)
            regressor = evaluated(self.regressor, (x0,), "regressor", (batch, n * m, p),
                                  "Y(x) of shape (B, n*m, p)", x0, at)
            offset = None
            if self.has_offset:
                offset = evaluated(self.regressor_offset, (x0,), "regressor_offset", (batch, n * m),
                                   "y0(x) of shape (B, n*m)", x0, at)
            t, u = x0.new_zeros(()), x0.new_zeros(batch, m)
            # as ClosedLoop.plant_rate calls it: Y(x) always, y0(x) where the signature takes ``offset``
            args = (t, x0, u, hidden, regressor) + ((offset,) if offset is not None and _takes_offset(self) else ())
            _check_true_derivative_signature(self, args)
            evaluated(self.true_derivative, args, "true_derivative", (batch, n), "the state derivative of shape (B, n)",
                      x0, at)
            if self.hidden_dim:
                evaluated(self.hidden_derivative, (t, x0, u, hidden), "hidden_derivative", (batch, self.hidden_dim),
                          "the hidden state's rate of shape (B, hidden_dim)", x0, at)

    def set_theta_true(self, theta: Sequence[float] | torch.Tensor) -> None:
        """The true parameters: (p,) for every run, or (B, p), one vector per run of a batch (Monte Carlo). A tensor
        keeps its precision (its values in the buffer's dtype); numbers are read in torch's default dtype."""
        # a float64 tensor read as the default float32 (a batch merged outside the run's dtype) lost 8 digits
        if not (isinstance(theta, torch.Tensor) and theta.is_floating_point()):
            theta = torch.as_tensor(theta, dtype=torch.get_default_dtype())
        if theta.ndim not in (1, 2) or theta.shape[-1:] != (self.p,):
            raise ConfigError("theta", f"({self.p},) or (B, {self.p}) true parameters (p = {self.p})",
                              tuple(theta.shape))
        self.register_buffer("theta_true", theta.to(self.theta_true) if hasattr(self, "theta_true") else theta)

    @contextmanager
    def for_runs(self, runs: torch.Tensor) -> Iterator[DriftFreePlant]:
        """Inside the block the plant is that of the runs ``runs`` (R,) of its batch: per-run true parameters are
        theirs, and so are the per-run settings of a plant that is also a
        :class:`~aac_torch.per_run.PerRunSettings`, so that a solver can evaluate only the rows of the runs that still
        step."""
        every = self.theta_true
        if every.ndim == 2:
            self._buffers["theta_true"] = every[runs]
        try:
            with settings_for_runs(self, runs):
                yield self
        finally:
            self._buffers["theta_true"] = every

    def theta_rows(self, rows: int) -> torch.Tensor:
        """theta_true for ``rows`` rows, (rows, p): B runs, or B runs at rows / B instants each, run-major (row
        b * S + s is run b), as the vectorised sampling evaluates them."""
        if self.theta_true.ndim == 1:
            return self.theta_true.expand(rows, self.p)
        return run_rows(self.theta_true, rows)

    # --- the parametrisation -----------------------------------------------------------------------------------
    def regressor(self, x: torch.Tensor) -> torch.Tensor:
        """Y(x): (B, n*m, p) with vec(g) = Y theta + y0."""
        raise NotImplementedError

    def regressor_offset(self, x: torch.Tensor) -> torch.Tensor:
        """y0(x): (B, n*m), the part of vec(g) free of theta. Zero unless the plant overrides it."""
        return x.new_zeros(x.shape[0], self.n * self.m)

    def vec_gain(self, x: torch.Tensor, theta: torch.Tensor, regressor: torch.Tensor | None = None,
                 offset: torch.Tensor | None = None) -> torch.Tensor:
        """vec(g(x, theta)): (B, n*m). Pass ``regressor`` = Y(x) and ``offset`` = y0(x) where already at hand."""
        return self._vec_column(x, theta, regressor, offset).squeeze(2)

    def _vec_column(self, x: torch.Tensor, theta: torch.Tensor, regressor: torch.Tensor | None,
                    offset: torch.Tensor | None) -> torch.Tensor:
        """vec(g(x, theta)) as a column, (B, n*m, 1): bmm's own shape, which :meth:`gain` views without a squeeze."""
        regressor = self.regressor(x) if regressor is None else regressor
        if theta.ndim == 1 or theta.shape[0] != x.shape[0]:  # one theta for every row ((B, p): an expand fewer)
            theta = theta.expand(x.shape[0], self.p)
        vec = torch.bmm(regressor, theta.unsqueeze(2))  # bmm: a 3-d @ is slower
        if not self.has_offset:
            return vec
        return vec + (self.regressor_offset(x) if offset is None else offset).unsqueeze(2)

    @property
    def has_offset(self) -> bool:
        """Whether vec(g) has a theta-free part y0(x), i.e. the plant overrides :meth:`regressor_offset`."""
        return type(self).regressor_offset is not DriftFreePlant.regressor_offset

    def gain(self, x: torch.Tensor, theta: torch.Tensor, regressor: torch.Tensor | None = None,
             offset: torch.Tensor | None = None) -> torch.Tensor:
        """g(x, theta): (B, n, m), undoing the column-major vec (column j is entries j*n ... j*n + n - 1)."""
        return self._vec_column(x, theta, regressor, offset).view(x.shape[0], self.m, self.n).transpose(1, 2)

    def lip_regressor(self, x: torch.Tensor, u: torch.Tensor, regressor: torch.Tensor | None = None,
                      offset: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """calY = (u^T kron I_n) Y(x): (B, n, p), and the theta-free drift (u^T kron I_n) y0(x): (B, n). Pass
        ``regressor`` = Y(x) and ``offset`` = y0(x) where already at hand."""
        b, weights = x.shape[0], u.unsqueeze(1)  # sum_j u_j (block j of Y): one bmm, not einsum's 8 us
        regressor = self.regressor(x) if regressor is None else regressor
        calY = torch.bmm(weights, regressor.reshape(b, self.m, self.n * self.p)).view(b, self.n, self.p)
        if not self.has_offset:
            return calY, x.new_zeros(b, self.n)
        offset = self.regressor_offset(x) if offset is None else offset
        return calY, torch.bmm(weights, offset.reshape(b, self.m, self.n)).squeeze(1)

    # --- the truth ---------------------------------------------------------------------------------------------
    def true_derivative(self, t: torch.Tensor, x: torch.Tensor, u: torch.Tensor, hidden: torch.Tensor | None = None,
                        regressor: torch.Tensor | None = None, offset: torch.Tensor | None = None) -> torch.Tensor:
        """The state derivative that moves the simulated plant: by default g(x, theta_true) u. ``regressor`` is
        Y(x) and ``offset`` y0(x) where the caller has them (an override may ignore them, or leave ``offset`` out
        of its signature: then it is not passed)."""
        gain = self.gain(x, self.theta_rows(x.shape[0]), regressor, offset)
        return torch.bmm(gain, u.unsqueeze(2)).squeeze(2)

    def initial_hidden(self, x0: torch.Tensor) -> torch.Tensor:
        """The hidden true state at t = 0: (B, hidden_dim)."""
        return x0.new_zeros(x0.shape[0], self.hidden_dim)

    def hidden_derivative(self, t: torch.Tensor, x: torch.Tensor, u: torch.Tensor,
                          hidden: torch.Tensor) -> torch.Tensor:
        """d/dt of the hidden true state: (B, hidden_dim)."""
        return hidden if not hidden.shape[-1] else torch.zeros_like(hidden)  # no hidden state: its empty rows

    def true_parameters(self, x: torch.Tensor, hidden: torch.Tensor) -> torch.Tensor:
        """The true theta at this instant, for logging: (B, p). Constant unless a truer model says otherwise."""
        return self.theta_rows(x.shape[0])

    def extra_signals(self, x: torch.Tensor, hidden: torch.Tensor) -> dict[str, torch.Tensor]:
        """Plant-specific signals to sample beside the standard ones: name -> (B, k). None by default."""
        return {}

    def optimal_value_matrix(self, Q: torch.Tensor, R: torch.Tensor) -> torch.Tensor | None:
        """P with V*(xbar) = xbar^T P xbar, the optimal value of the quadratic cost xbar^T Q xbar + u^T R u for the
        true theta, where a plant knows it (for validation: metrics.json's ``critic_error`` maps P onto a quadratic
        polynomial basis): (n, n), or (B, n, n) for per-run true parameters or per-run Q (B, n, n) or R (B, m, m) (a
        batch of several costs); None otherwise."""
        return None


def evaluated(method: Callable[..., torch.Tensor], args: tuple, name: str, shape: tuple[int, ...], what: str,
              like: torch.Tensor | None = None, at: str = "x0") -> torch.Tensor:
    """``method(*args)``, checked to be a finite tensor of ``shape``, and where ``like`` is given in its dtype and on
    its device (the run's); a ConfigError on ``name`` otherwise. ``at`` says where it was evaluated, for the
    message."""
    expected = f"{what} = {shape} at {at}, finite"
    try:
        value = method(*args)
    except Exception as error:  # noqa: BLE001 - a user's plant failing on its own contract is a config problem
        got = one_line(error)
        if torch.is_inference_mode_enabled() and "grad" in got:  # autograd inside a method, under simulate's mode
            got += (" (simulate runs under torch.inference_mode(): differentiate a clone of x within "
                    "torch.inference_mode(False), or with torch.func)")
        raise ConfigError(name, expected, got) from None
    if not isinstance(value, torch.Tensor):
        raise ConfigError(name, expected, type(value).__name__)
    if tuple(value.shape) != shape:
        raise ConfigError(name, expected, tuple(value.shape))
    # else a later method fails on the mix, and its message names neither the method nor the dtype
    if like is not None and value.dtype != like.dtype:
        raise ConfigError(name, f"{what} in {dtype_name(like.dtype)} (the run's dtype)", dtype_name(value.dtype))
    if like is not None and value.device != like.device:
        raise ConfigError(name, f"{what} on {like.device} (the run's device)", str(value.device))
    if value.is_floating_point() and not torch.isfinite(value).all():
        raise ConfigError(name, expected, "non-finite values")
    return value


def _takes_offset(plant: DriftFreePlant) -> bool:
    """Whether the plant's true_derivative takes ``offset`` (y0(x)): the closed loop passes it only then."""
    try:
        return "offset" in inspect.signature(plant.true_derivative).parameters
    except (TypeError, ValueError):  # no signature to read: called without it
        return False


def _check_true_derivative_signature(plant: DriftFreePlant, args: tuple) -> None:
    """A ConfigError on true_derivative unless it takes ``args``, the arguments the closed loop passes."""
    try:
        inspect.signature(plant.true_derivative).bind(*args)
    except ValueError:  # no signature to read: the call itself shows
        return
    except TypeError as error:
        raise ConfigError("true_derivative", "a method true_derivative(t, x, u, hidden=None, regressor=None, "
                          "offset=None) (the closed loop passes Y(x) as regressor, and y0(x) as offset where it "
                          "takes one)", one_line(error)) from None


def _integer(value: object) -> int | None:
    """``value`` as a Python int where it is an integral number other than a bool, else None."""
    if isinstance(value, bool):
        return None
    try:
        return operator.index(value)
    except TypeError:
        return None

