"""Bellman-error extrapolation (learning=extrapolated): its laws against a hand computation, the points, the switch,
its errors on their keys and what it learns without probing."""

from __future__ import annotations

import pytest
import torch

import aac_torch as aac
from aac_torch.learning.extrapolation import AroundStatePoints, BoxPoints, GridPoints, PointSignals
from aac_torch.outputs.tensorboard import TensorBoardLogger

TOLERANCE = 1e-10


def _system(**laws):
    """The WMR paper's closed loop with learning=extrapolated on five box points, built from the packaged config."""
    overrides = ["learning=extrapolated", "learning.points.count=5", "probing=none"]
    overrides += [f"learning.{key}={value}" for key, value in laws.items()]
    return aac.build(aac.compose(*overrides)).system


def _state(system, generator):
    """A state of two runs off the goal, weights well inside the projection balls, Gamma positive definite."""
    n, features, p = system.plant.n, system.basis.n_features, system.plant.p
    x = system.x_desired + torch.randn(2, n, generator=generator, dtype=torch.float64)
    spread = torch.randn(2, features, features, generator=generator, dtype=torch.float64)
    gamma = spread @ spread.transpose(1, 2) + torch.eye(features, dtype=torch.float64)
    return aac.State(x=x, Wc=torch.rand(2, features, generator=generator, dtype=torch.float64) + 1.0,
                     Wa=torch.rand(2, features, generator=generator, dtype=torch.float64) + 1.0, Gamma=gamma,
                     theta_hat=torch.rand(2, p, generator=generator, dtype=torch.float64) + 0.5,
                     J=torch.zeros(2, dtype=torch.float64), hidden=torch.zeros(2, 0, dtype=torch.float64))


def _by_hand(system, state):
    """The paper's laws computed one run and one point at a time, with G_phi formed explicitly."""
    laws, cost = system.extrapolation, system.cost
    r_inv = torch.linalg.inv(cost.R)
    rates = []
    for b in range(state.x.shape[0]):
        wc, wa, gamma, theta = state.Wc[b], state.Wa[b], state.Gamma[b], state.theta_hat[b]

        def terms(x):  # omega, delta, rho, G_phi at the state x
            xbar = x - system.x_desired
            jacobian = system.basis.jacobian(xbar[None])[0]  # phi' (N, n)
            g = system.plant.gain(x[None], theta[None])[0]  # (n, m)
            u = -0.5 * r_inv @ g.T @ jacobian.T @ wa
            omega = jacobian @ g @ u
            delta = wc @ omega + xbar @ cost.Q @ xbar + u @ cost.R @ u
            return omega, delta, 1 + laws.nu * omega @ gamma @ omega, jacobian @ g @ r_inv @ g.T @ jacobian.T

        omega, delta, rho, g_phi = terms(state.x[b])
        points = laws.points(state.x[b:b + 1], system.x_desired)[0]
        at_points = [terms(x) for x in points]
        count = len(at_points)
        wc_rate = -laws.eta_c1 * gamma @ omega / rho * delta \
            - laws.eta_c2 / count * sum(gamma @ o / r * d for o, d, r, _ in at_points)
        fade = max(0.0, 1 - torch.trace(gamma).item() / laws.gamma_bound)
        gamma_rate = laws.beta * fade * gamma - laws.eta_c1 * gamma @ torch.outer(omega, omega) @ gamma / rho ** 2
        pushed = laws.eta_c1 * torch.outer(g_phi.T @ wa, omega) / (4 * rho) \
            + sum(laws.eta_c2 * torch.outer(g.T @ wa, o) / (4 * count * r) for o, _, r, g in at_points)
        wa_rate = -laws.eta_a1 * (wa - wc) - laws.eta_a2 * wa + pushed @ wc
        rates.append((wc_rate, gamma_rate, wa_rate))
    return [torch.stack(parts) for parts in zip(*rates)]


@pytest.mark.parametrize("laws", [{}, {"eta_c1": 0.0, "beta": 0.0}, {"eta_c2": 3.0, "eta_a2": 0.5, "nu": 0.2}])
def test_the_rates_are_the_papers_laws_computed_by_hand(laws):
    system = _system(**laws)
    state = _state(system, torch.Generator().manual_seed(1))
    rates = system.rates(torch.tensor(0.0), state, system.new_stack(2))
    wc_rate, gamma_rate, wa_rate = _by_hand(system, state)
    torch.testing.assert_close(rates[1], wc_rate, rtol=TOLERANCE, atol=TOLERANCE)
    torch.testing.assert_close(rates[3], gamma_rate, rtol=TOLERANCE, atol=TOLERANCE)
    torch.testing.assert_close(rates[2], wa_rate, rtol=TOLERANCE, atol=TOLERANCE)


def test_with_eta_c2_zero_the_extrapolated_terms_vanish_exactly():
    """With eta_c2 = 0, moving every point leaves each rate bit for bit the same: nothing of the points is left."""
    system = _system(eta_c2=0.0)
    state = _state(system, torch.Generator().manual_seed(2))
    laws, s = system.extrapolation, system.signals(torch.tensor(0.0), state)
    before = laws.rates(state.Wc, state.Wa, state.Gamma, s.w, s.delta, system.point_signals(state))
    moved = PointSignals(*(100 * torch.rand_like(part) for part in system.point_signals(state)))
    after = laws.rates(state.Wc, state.Wa, state.Gamma, s.w, s.delta, moved)
    for part_before, part_after in zip(before, after):
        assert torch.equal(part_before, part_after)


def test_the_points_are_where_their_docstrings_say():
    goal, x = torch.tensor([1.0, -2.0]), torch.tensor([[0.0, 0.0], [3.0, 4.0]])
    box = BoxPoints(2, reach=2.0, count=50, seed=3)(x, goal)
    assert box.shape == (2, 50, 2) and torch.equal(box[0], box[1])
    assert ((box - goal).abs() <= 2.0).all() and ((box - goal).abs().amax(dim=1) > 1.5).all()
    assert torch.equal(box, BoxPoints(2, reach=2.0, count=50, seed=3)(x, goal))  # seeded
    assert not torch.equal(box, BoxPoints(2, reach=2.0, count=50, seed=4)(x, goal))
    grid = GridPoints(2, radius=[1.0, 0.5], per_axis=3)(x, goal)[0]
    assert grid.shape == (9, 2)
    assert {tuple(p) for p in (grid - goal).tolist()} == {(a, b) for a in (-1.0, 0.0, 1.0) for b in (-0.5, 0.0, 0.5)}
    around = AroundStatePoints(2, reach=2.0, count=4, seed=0)(x, goal)
    torch.testing.assert_close(around[1] - around[0], (x[1] - x[0]).expand(4, 2), rtol=0, atol=1e-15)
    assert ((around - x[:, None]).abs() <= 1.0).all()  # radius reach / 2


@pytest.mark.parametrize("override, key", [
    ("learning.eta_c2=-1", "learning.eta_c2"), ("learning.eta_a1=0", "learning.eta_a1"),
    ("learning.gamma_bound=100", "learning.gamma_bound"),  # below tr Gamma(0) = c2 N = 100 * 6
    ("learning.points.count=0", "learning.points.count"), ("learning.points.radius=[1, 2]", "learning.points.radius"),
    ("learning.points.radius=-1", "learning.points.radius"), ("learning.points.seed=1.5", "learning.points.seed"),
    # points so far out that the quadratic basis overflows there (a LinAlgError at the first sample, exit 1)
    ("learning.points.radius=1e100", "learning.points.radius"),
    ("learning.points.radius=[1e300, 1, 1]", "learning.points.radius"),
])
def test_a_bad_value_is_a_config_error_on_its_key(override, key):
    with pytest.raises(aac.ConfigError) as caught:
        aac.build(aac.compose("learning=extrapolated", override))
    assert caught.value.key == key, str(caught.value)


def test_the_excitation_of_a_row_whose_regressors_overflow_is_nan_and_the_others_are_as_alone():
    omega = torch.randn(3, 5, 2, dtype=torch.float64)
    omega[1, 2] = torch.tensor([1e200, 1.0])  # its square overflows: eigvalsh fails on the whole batch for it
    delta = torch.zeros(3, 5, dtype=torch.float64)
    excitation = aac.BellmanExtrapolation.excitation(PointSignals(omega, delta))
    assert torch.isnan(excitation[1]) and torch.isfinite(excitation[[0, 2]]).all()
    for row in (0, 2):
        alone = aac.BellmanExtrapolation.excitation(PointSignals(omega[row:row + 1], delta[row:row + 1]))
        assert excitation[row] == alone[0]
        gram = omega[row].T @ omega[row] / 5
        torch.testing.assert_close(excitation[row], torch.linalg.eigvalsh(gram)[0], rtol=1e-12, atol=0)


def test_a_grid_too_big_for_the_plant_names_per_axis():
    with pytest.raises(aac.ConfigError, match="at most 4096 points") as caught:
        aac.build(aac.compose("experiment=ibvs_paper", "learning=extrapolated", "learning/points=grid"))
    assert caught.value.key == "learning.points.per_axis"


class WrongPoints(aac.ExtrapolationPoints):
    """A user's points that forget the points axis."""

    def __init__(self, n, reach, count=3, **box_keys):  # the box option's radius and seed come along
        super().__init__(n, count)

    def forward(self, x, x_desired):
        return x


def test_a_users_points_that_break_the_contract_are_named():
    with pytest.raises(aac.ConfigError, match=r"forward: points \(R, count, n\) = \(2, 32, 3\)") as caught:
        aac.build(aac.compose("learning=extrapolated", f"learning.points._target_={__name__}.WrongPoints"))
    assert caught.value.key == "learning.points._target_"


def test_the_extrapolations_signals_are_sampled_and_logged(tmp_path):
    result = aac.run(aac.build(aac.compose("learning=extrapolated", "t_final=0.5", "output.figures=false")))
    error, excitation = result.trajectory["extrapolated_bellman_error"], result.trajectory["extrapolation_excitation"]
    assert error.shape == excitation.shape == result.trajectory["value"].shape
    assert (error >= 0).all() and (excitation > 0).all()  # the 32 box points excite all six features
    logger = TensorBoardLogger(tmp_path)
    columns = logger._columns(result.simulation.samples)
    logger.writer.close()
    assert {"bellman/extrapolated_mean_abs", "bellman/extrapolation_lambda_min"} <= set(columns)


@pytest.mark.slow
def test_without_probing_only_the_extrapolated_laws_learn_the_riccati_critic():
    """The issue's check: on linear_optimal with probing=none the extrapolated critic reaches W* within 2 %, the
    paper's laws do not (no excitation along a trajectory that decays to the goal); within 15 s of its 60 s, and
    without its J* and rollouts, which this check does not read."""
    quick = ("t_final=15", "output.figures=false", "optimal.enabled=false", "evaluate.enabled=false")
    errors = {learning: aac.run(aac.build(aac.compose("experiment=linear_optimal", "probing=none",
                                                      f"learning={learning}", *quick)))
              .metrics["critic_error"][0] for learning in ("aac", "extrapolated")}
    assert errors["extrapolated"] < 0.02 < 0.5 < errors["aac"], errors
