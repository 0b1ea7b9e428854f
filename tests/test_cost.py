"""The local cost r = Q(xbar) + u^T R u: quadratic Q in its config forms, a user's Q(xbar) by _target_ (a function
or an nn.Module from a module outside the package), its checks, and its effect on the Bellman error."""

import textwrap

import pytest
import torch

from aac_torch import compose
from aac_torch.closed_loop import ClosedLoop
from aac_torch.errors import ConfigError
from aac_torch.experiment import build
from aac_torch.learning import Cost, QuadraticCost, QuadraticStateCost

USER_MODULE = '''
import torch
from torch import nn


def quartic(xbar, scale=1.0):
    """Q(xbar) = scale * sum xbar_i^4."""
    return scale * (xbar ** 4).sum(dim=-1)


class Weighted(nn.Module):
    """Q(xbar) = sum w_i xbar_i^2 + |xbar|^4."""

    def __init__(self, weights):
        super().__init__()
        self.register_buffer("weights", torch.as_tensor(weights, dtype=torch.get_default_dtype()))

    def forward(self, xbar):
        return (self.weights * xbar ** 2).sum(dim=-1) + (xbar ** 2).sum(dim=-1) ** 2


def wrong_shape(xbar):
    return xbar ** 2
'''


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """A module named usercost, importable as a user's own would be (on sys.path, outside the package)."""
    (tmp_path / "usercost.py").write_text(textwrap.dedent(USER_MODULE))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "usercost"


def composed(*overrides):
    return compose(*overrides)


def test_quadratic_forms_give_the_matrix():
    assert torch.equal(QuadraticStateCost(3, 2.0).Q, 2.0 * torch.eye(3))
    assert torch.equal(QuadraticStateCost(2, [1.0, 3.0]).Q, torch.diag(torch.tensor([1.0, 3.0])))
    cost = Cost(2, 1, Q=[[2.0, 1.0], [1.0, 3.0]], R=4.0)
    # xbar = (1, -2): 2 - 2 - 2 + 12 = 10; u = 0.5: 4 * 0.25 = 1
    torch.testing.assert_close(cost(torch.tensor([[1.0, -2.0]]), torch.tensor([[0.5]])), torch.tensor([11.0]))
    torch.testing.assert_close(cost.R_inv, torch.tensor([[0.25]]))


def test_a_callable_state_cost_replaces_the_quadratic():
    cost = Cost(2, 2, Q=lambda xbar: (xbar.abs() ** 3).sum(dim=-1), R=[1.0, 2.0])
    assert cost.Q is None
    xbar, u = torch.tensor([[1.0, -2.0], [0.0, 0.0]]), torch.tensor([[1.0, 1.0], [0.0, -1.0]])
    # Q: 1 + 8 = 9 and 0; u^T R u: 1 + 2 = 3 and 2
    torch.testing.assert_close(cost.state_cost(xbar), torch.tensor([9.0, 0.0]))
    torch.testing.assert_close(cost(xbar, u), torch.tensor([12.0, 2.0]))


@pytest.mark.parametrize("function, expected", [
    (lambda xbar: xbar ** 2, "shape"),
    (lambda xbar: -(xbar ** 2).sum(dim=-1), "positive definite"),
    (lambda xbar: (xbar ** 2).sum(dim=-1) + 1.0, "positive definite"),
    (lambda xbar: xbar.sum(), "shape"),
    (lambda xbar: xbar.not_a_method(), "callable Q"),
])
def test_bad_state_cost_names_the_key(function, expected):
    with pytest.raises(ConfigError, match=f"^Q: expected .*{expected}"):
        Cost(2, 2, Q=function)


def test_quadratic_cost_insists_on_a_matrix():
    with pytest.raises(ConfigError, match="^Q: expected a matrix"):
        QuadraticCost(2, 2, Q=lambda xbar: (xbar ** 2).sum(dim=-1))


def test_quadratic_config_stays_short():
    cost = build(composed()).system.cost  # the WMR paper experiment: cost.Q: 2.0, cost.R: 1.0
    assert isinstance(cost.state_function, QuadraticStateCost)
    torch.testing.assert_close(cost.Q, 2.0 * torch.eye(3))
    torch.testing.assert_close(cost.R, torch.eye(2))


def test_user_function_by_target(user_module):
    cost = build(composed(f"cost.Q={{_target_:{user_module}.quartic,scale:3.0}}")).system.cost
    assert cost.Q is None
    xbar = torch.tensor([[1.0, 2.0, -1.0]])
    torch.testing.assert_close(cost.state_cost(xbar), torch.tensor([3.0 * (1 + 16 + 1)]))


def test_user_module_by_target(user_module):
    cost = build(composed(f"cost.Q={{_target_:{user_module}.Weighted,weights:[1.0,2.0,3.0]}}")).system.cost
    assert isinstance(cost.state_function, torch.nn.Module) and cost.Q is None
    xbar = torch.tensor([[1.0, -1.0, 0.5]])
    # 1 + 2 + 0.75 + (1 + 1 + 0.25)^2
    torch.testing.assert_close(cost.state_cost(xbar), torch.tensor([3.75 + 2.25 ** 2]))


@pytest.mark.parametrize("node", ["{_target_:usercost.nowhere}", "{_target_:usercost.wrong_shape}",
                                  "{_target_:usercost.Weighted,height:2}", "{_target_:usercost.quartic,scale:-1}"])
def test_bad_user_state_cost_is_a_config_error_on_cost_Q(user_module, node):
    with pytest.raises(ConfigError, match=r"^cost\.Q(\._target_)?: expected"):
        build(composed(f"cost.Q={node}"))


def test_user_state_cost_enters_the_bellman_error(user_module):
    """One state, one input: xdot = theta B0 u with B0 = 1, basis [x1^2], R = 2, Q(xbar) = 3 xbar^4.

    At x = 2 (x_d = 0), theta_hat = 0.5, Wc = 1, Wa = 3: phi' = 2 x = 4, phi' g = 4 * 0.5 = 2,
    u_hat = -1/2 R^-1 (phi' g) Wa = -1/2 * 1/2 * 2 * 3 = -1.5, w = phi' g u_hat = -3,
    delta = Wc w + Q(xbar) + u_hat R u_hat = -3 + 3 * 16 + 2 * 2.25 = 49.5.
    """
    common = ["experiment=linear_optimal", "plant.B0=[[1.0]]", "x0=[2.0]", "x_d=[0.0]", "basis.terms=['x1^2']",
              "cost.R=2.0", "critic.initial_weights=1.0", "actor.initial_weights=3.0", "estimator.theta_hat0=0.5",
              "probing.amplitudes=0.0", "probing.frequencies=1.0"]  # no probe (it does not enter delta anyway)
    deltas = {}
    # the experiment's Q is a list, which Hydra cannot merge with a dict: null first, then the node
    for name, q in [("user", f"cost.Q={{_target_:{user_module}.quartic,scale:3.0}}"), ("zero", "cost.Q=0.0")]:
        experiment = build(composed(*common, "cost.Q=null", q))
        system = experiment.system
        signals = system.signals(torch.tensor(0.0), system.initial_state(experiment.x0))
        torch.testing.assert_close(signals.u_hat, torch.tensor([[-1.5]]), rtol=0, atol=1e-15)
        torch.testing.assert_close(signals.w, torch.tensor([[-3.0]]), rtol=0, atol=1e-15)
        deltas[name] = signals.delta
    torch.testing.assert_close(deltas["user"], torch.tensor([49.5]), rtol=0, atol=1e-13)
    torch.testing.assert_close(deltas["user"] - deltas["zero"], torch.tensor([48.0]), rtol=0, atol=1e-13)


def test_a_cost_with_its_own_forward_gives_the_bellman_error_and_J():
    """The closed loop splits r into Q(xbar) (once, for the Bellman error and J) and u^T R u only for Cost's own
    forward; a subclass's forward is called for both, as before."""

    class Doubled(Cost):
        def forward(self, xbar, u, x=None, theta=None):
            return 2.0 * super().forward(xbar, u, x=x, theta=theta)

    common = ["experiment=linear_optimal", "x0=[2.0, -1.0]", "probing.amplitudes=0.0", "probing.frequencies=1.0"]
    experiment = build(composed(*common))
    system, t = experiment.system, torch.tensor(0.3)
    state = system.initial_state(experiment.x0)
    assert system._splits_cost
    plain = system.signals(t, state), system.rates(t, state, system.new_stack(1))
    doubled_cost = Doubled(system.plant.n, system.plant.m, Q=system.cost.Q, R=system.cost.R)
    system = ClosedLoop(system.plant, system.basis, doubled_cost, system.critic, system.actor, system.estimator,
                        system.probe, system.x_desired)
    assert not system._splits_cost
    doubled = system.signals(t, state), system.rates(t, state, system.new_stack(1))
    running = plain[0].delta - (state.Wc * plain[0].w).sum(-1)
    torch.testing.assert_close(doubled[0].delta - (state.Wc * doubled[0].w).sum(-1), 2 * running, rtol=0, atol=1e-12)
    torch.testing.assert_close(doubled[1][5], 2 * plain[1][5], rtol=0, atol=1e-12)
    assert doubled[0].state_cost is None


def _spd(count: int, size: int, generator: torch.Generator) -> torch.Tensor:
    factors = torch.randn(count, size, size, generator=generator)
    return factors @ factors.transpose(-1, -2) + 0.5 * torch.eye(size)


def test_per_run_cost_weights_give_each_row_its_run_s_quadratic_forms():
    generator = torch.Generator().manual_seed(0)
    cost = Cost(2, 2, Q=[1.0, 2.0], R=1.0)
    R, Q = _spd(3, 2, generator), _spd(3, 2, generator)
    cost.set_per_run("R", R)
    cost.state_function.set_per_run("Q", Q)
    # three runs at two instants each, run-major (row b * 2 + s is run b), as the vectorised sampling lays them out
    u, xbar = torch.randn(6, 2, generator=generator), torch.randn(6, 2, generator=generator)
    expected = (torch.einsum("ri,rij,rj->r", xbar, Q.repeat_interleave(2, dim=0), xbar)
                + torch.einsum("ri,rij,rj->r", u, R.repeat_interleave(2, dim=0), u))
    torch.testing.assert_close(cost(xbar, u), expected, rtol=1e-12, atol=0.0)
    points = torch.randn(3, 4, 2, generator=generator)  # four points of each run (an extra axis)
    torch.testing.assert_close(cost.control_cost(points), torch.einsum("rpi,rij,rpj->rp", points, R, points),
                               rtol=1e-12, atol=0.0)
    with cost.for_runs(torch.tensor([2, 0])):  # a per-run solver's subset of the runs
        torch.testing.assert_close(cost.control_cost(u[:2]), torch.einsum("ri,rij,rj->r", u[:2], R[[2, 0]], u[:2]),
                                   rtol=1e-12, atol=0.0)


def test_per_run_control_matrices_give_each_run_the_control_of_its_own_r():
    from aac_torch.bases import PolynomialBasis  # noqa: PLC0415
    from aac_torch.learning import Actor  # noqa: PLC0415

    generator = torch.Generator().manual_seed(1)
    basis = PolynomialBasis(2)
    R = _spd(3, 2, generator)
    actor = Actor(basis, R=torch.eye(2))
    actor.set_per_run("control_matrix", (-0.5 * torch.linalg.inv(R)).transpose(-1, -2))
    weights = torch.randn(3, basis.n_features, generator=generator)
    phi_gain = torch.randn(3, basis.n_features, 2, generator=generator)
    # u_hat = -1/2 R^-1 (phi' g)^T Wa, each run with its R (eq:ApproxValueControl)
    expected = -0.5 * torch.linalg.solve(R, torch.einsum("rnm,rn->rm", phi_gain, weights))
    torch.testing.assert_close(actor.control(weights, phi_gain), expected, rtol=1e-12, atol=1e-15)
