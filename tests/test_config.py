"""Composing the Hydra config and building every object from it."""

import math

import pytest
import torch

from aac_torch import compose
from aac_torch.errors import ConfigError
from aac_torch.experiment import build


def composed(*overrides):
    return compose(*overrides)


def test_default_config_is_the_paper_wmr_experiment():
    cfg = composed()
    assert cfg.plant._target_.endswith("WheeledMobileRobot")
    assert list(cfg.x0) == pytest.approx([2.0, 2.0, math.pi / 4], abs=1e-15)
    assert list(cfg.x_d) == pytest.approx([0.0, 0.0, math.pi / 2], abs=1e-15)
    assert (cfg.plant.a, cfg.plant.b) == (1.5, 1.0)
    assert (cfg.cost.Q, cfg.cost.R) == (2.0, 1.0)
    assert list(cfg.estimator.theta_hat0) == [1.0, 0.5]
    assert (cfg.critic.initial_weights, cfg.actor.initial_weights) == (5.0, 10.0)
    assert (cfg.critic.gamma_c, cfg.critic.c2, cfg.critic.c1) == (10.0, 100.0, 10.0)
    assert (cfg.actor.gamma_a, cfg.actor.gamma_a2) == (0.01, 10.9)
    assert (cfg.estimator.gamma_theta, cfg.estimator.k_cl) == (0.01, 50.0)
    assert list(cfg.basis.terms) == ["x1^2", "x2^2", "x3^2", "x1x2", "x2x3", "x1x3"]
    assert cfg.probing._target_.endswith("PaperProbe") and cfg.t_final == 20.0


def test_build_gives_the_paper_objects():
    experiment = build(composed("batch.size=3"))
    system = experiment.system
    assert experiment.x0.shape == (3, 3) and experiment.x0.dtype == torch.float64
    torch.testing.assert_close(experiment.x0[0], torch.tensor([2.0, 2.0, math.pi / 4]))
    assert (experiment.x0[1:] - experiment.x0[0]).abs().max() <= 0.1
    torch.testing.assert_close(system.cost.Q, 2.0 * torch.eye(3))
    assert system.basis.n_features == 6 and system.critic.gamma == 10.0  # Gamma rate defaults to gamma_c
    torch.testing.assert_close(system.plant.theta_true, torch.tensor([1.5, 1.0]))


def test_batch_spread_is_seeded():
    first, again = build(composed("batch.size=4", "seed=7")).x0, build(composed("batch.size=4", "seed=7")).x0
    other = build(composed("batch.size=4", "seed=8")).x0
    torch.testing.assert_close(first, again, rtol=0, atol=0)
    assert not torch.equal(first, other)


@pytest.mark.parametrize("overrides, key", [
    (["x0=[1.0,2.0]"], "x0"),
    (["x_d=[0,0,0,0]"], "x_d"),
    (["cost.R=[[1,0],[0,-1]]"], "cost.R"),
    (["critic.initial_weights=[1,2,3]"], "critic.initial_weights"),
    (["estimator.theta_hat0=[1,2,3]"], "estimator.theta_hat0"),
    (["batch.size=0"], "batch.size"),
    (["solver.method=leapfrog"], "solver.method"),
    (["solver=rk4", "solver.options.step_size=0"], "solver.options.step_size"),
    (["+plant.mass=3"], "plant"),
    (["critic.gamma_c=-1"], "critic.gamma_c"),
])
def test_bad_config_names_the_key(overrides, key):
    with pytest.raises(ConfigError, match=f"^{key}: expected"):
        build(composed(*overrides))


def test_ibvs_paper_config_reads_pixels_through_the_camera():
    experiment = build(composed("experiment=ibvs_paper"))
    camera, system = experiment.camera, experiment.system
    assert camera.focal_length == (800.0, 800.0) and camera.principal_point == (500.0, 500.0)
    torch.testing.assert_close(camera.pixels_from_features(experiment.x0)[0],
                               torch.tensor([[50.0, 50.0], [100.0, 50.0], [100.0, 100.0], [50.0, 100.0]]))
    torch.testing.assert_close(camera.pixels_from_features(system.x_desired),
                               torch.tensor([[825.0, 790.0], [860.0, 825.0], [825.0, 860.0], [790.0, 825.0]]))
    assert system.basis.n_features == 36 and system.plant.p == 1
    torch.testing.assert_close(system.cost.R, 60 * torch.diag(torch.tensor([100.0] * 3 + [10.0] * 3)))
    torch.testing.assert_close(system.cost.Q, 800 * torch.eye(8))
    assert system.policy is None
    assert build(composed("experiment=ibvs_paper", "controller=classic_ibvs")).system.policy is not None


@pytest.mark.parametrize("overrides, key", [
    (["experiment=ibvs_paper", "x0_pixels=[[50,50],[100,50]]"], "x0_pixels"),
    (["experiment=ibvs_paper", "x_d_pixels=[[825,790],[860,825],[825,860],[1790,825]]"], "x_d_pixels"),
    (["experiment=ibvs_paper", "x0=[0,0,0,0,0,0,0,0]"], "x0"),
    (["experiment=ibvs_paper", "plant.depth_model=elastic"], "plant.depth_model"),
    (["experiment=ibvs_paper", "controller=classic_ibvs", "controller.policy.depth=guess"], "controller.policy.depth"),
])
def test_bad_ibvs_config_names_the_key(overrides, key):
    with pytest.raises(ConfigError, match=f"^{key}: expected"):
        build(composed(*overrides))


def test_a_key_that_a_free_form_node_does_not_hold_yet_says_how_to_add_it():
    """solver.options takes torchdiffeq's options, most of them not in the packaged config: a plain override of one
    was refused as "not in struct", with nothing said of the + that adds it."""
    import aac_torch as aac

    with pytest.raises(ConfigError, match=r"^solver.options.first_step: .* add it with \+solver.options.first_step="):
        aac.compose("solver.options.first_step=0.01")
    assert aac.compose("+solver.options.first_step=0.01").solver.options.first_step == 0.01
