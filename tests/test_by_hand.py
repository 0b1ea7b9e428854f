"""A loop put together in Python, without a config, is checked as the builder checks one: a ConfigError on the
argument that does not fit, raised where it is given (the loop, simulate, a constructor), never a shape error of
torch at the first step."""

import copy
import math

import pytest
import torch
from omegaconf import open_dict

import aac_torch as aac


@pytest.fixture(scope="module")
def wmr():
    """The default experiment's parts (the WMR: n = 3, m = 2, p = 2, six features)."""
    experiment = aac.build(aac.compose("t_final=0.2", "output.figures=false", "output.tensorboard=false"))
    system = experiment.system
    parts = dict(plant=system.plant, basis=system.basis, cost=system.cost, critic=system.critic, actor=system.actor,
                 estimator=system.estimator, probe=system.probe, x_desired=system.x_desired)
    return experiment, parts


def _loop(parts, **changed):
    given = parts | changed
    return aac.ClosedLoop(given["plant"], given["basis"], given["cost"], given["critic"], given["actor"],
                          given["estimator"], given["probe"], given["x_desired"])


MISFITS = {  # the part given instead -> the key of the error
    "basis of 2 inputs": (lambda p: dict(basis=aac.PolynomialBasis(2)), "basis.n_inputs"),
    "critic on another basis": (lambda p: dict(critic=aac.Critic(aac.PolynomialBasis(3, degrees=[2, 4]))),
                                "critic.basis"),
    "actor on another basis": (lambda p: dict(actor=aac.Actor(aac.PolynomialBasis(3, degrees=[3]), R=torch.eye(2))),
                               "actor.basis"),
    "estimator of 3 parameters": (lambda p: dict(estimator=aac.ConcurrentLearningEstimator(3)),
                                  "estimator.n_params"),
    "cost of 3 inputs": (lambda p: dict(cost=aac.Cost(3, 3)), "cost.R"),
    "cost of 4 states": (lambda p: dict(cost=aac.Cost(4, 2)), "cost.Q"),
    "actor of 3 inputs": (lambda p: dict(actor=aac.Actor(p["basis"], R=torch.eye(3))), "actor.R"),
    "goal of 2 numbers": (lambda p: dict(x_desired=torch.zeros(2)), "x_desired"),
    "goal not finite": (lambda p: dict(x_desired=torch.tensor([math.nan, 0.0, 0.0])), "x_desired"),
    "no plant": (lambda p: dict(plant=None), "plant"),
    "a basis that is not one": (lambda p: dict(basis=torch.nn.Identity()), "basis"),
    # a part in float32 in a float64 loop: a dtype error of torch at the first step (vecdot, addmm, bmm)
    "critic in float32": (lambda p: dict(critic=copy.deepcopy(p["critic"]).float()), "critic"),
    "actor in float32": (lambda p: dict(actor=copy.deepcopy(p["actor"]).float()), "actor"),
    "estimator in float32": (lambda p: dict(estimator=copy.deepcopy(p["estimator"]).float()), "estimator"),
    "cost in float32": (lambda p: dict(cost=copy.deepcopy(p["cost"]).float()), "cost"),
}


@pytest.mark.parametrize("misfit", MISFITS)
def test_a_part_that_does_not_fit_the_loop_is_refused_on_its_argument(wmr, misfit):
    _, parts = wmr
    change, key = MISFITS[misfit]
    with pytest.raises(aac.ConfigError, match=f"^{key}: expected"):
        _loop(parts, **change(parts))


def test_a_goal_given_as_a_list_is_the_plant_s_tensor(wmr):
    _, parts = wmr
    system = _loop(parts, x_desired=[0.0, 0.0, 0.0])
    assert system.x_desired.dtype == parts["plant"].theta_true.dtype and system.x_desired.shape == (3,)


INITIAL_STATES = {  # x0 -> what the error says
    "one number short": (lambda x0: x0[:, :2], "B, n = 3"),
    "no batch axis": (lambda x0: x0[0], "B, n = 3"),
    "no run": (lambda x0: x0[:0], "B >= 1"),
    "a list": (lambda x0: x0.tolist(), "B, n = 3"),
    "float32": (lambda x0: x0.float(), "dtype"),
    "integers": (lambda x0: x0.long(), "dtype"),
    "not finite": (lambda x0: torch.full_like(x0, math.inf), "finite"),
}


@pytest.mark.parametrize("case", INITIAL_STATES)
def test_simulate_refuses_initial_states_that_do_not_fit_before_the_first_step(wmr, case):
    experiment, _ = wmr
    change, expected = INITIAL_STATES[case]
    with pytest.raises(aac.ConfigError, match=f"^x0: expected .*{expected}"):
        aac.simulate(experiment.system, change(experiment.x0), 0.2, 0.01)


def test_true_parameters_of_another_batch_are_refused(wmr):
    experiment, parts = wmr
    plant = aac.WheeledMobileRobot()
    plant.set_theta_true(torch.tensor([[1.5, 1.0], [1.4, 1.1]]))
    system = _loop(parts, plant=plant)
    with pytest.raises(aac.ConfigError, match=r"^plant.theta_true: expected .*\(B = 3, p\), got \(2, 2\)"):
        aac.simulate(system, experiment.x0.expand(3, 3).clone(), 0.2, 0.01)


class _TransposedRegressor(aac.WheeledMobileRobot):
    def regressor(self, x):
        return super().regressor(x).transpose(1, 2)


def test_a_plant_that_breaks_its_contract_is_refused_by_simulate_on_its_method(wmr):
    experiment, parts = wmr
    system = _loop(parts, plant=_TransposedRegressor())
    with pytest.raises(aac.ConfigError, match=r"^plant.regressor: expected Y\(x\) of shape"):
        aac.simulate(system, experiment.x0, 0.2, 0.01)


@pytest.mark.parametrize("R, expected", [(torch.tensor([[1.0, 2.0], [0.0, 1.0]]), "a symmetric matrix"),
                                         (-torch.eye(2), "a positive definite matrix"),
                                         (torch.full((2, 2), math.nan), "finite entries"),
                                         (1.0, r"a symmetric positive-definite \(m, m\) matrix"),
                                         ("R", r"a symmetric positive-definite \(m, m\) matrix")])
def test_the_actor_refuses_an_input_weight_that_is_not_positive_definite(R, expected):
    with pytest.raises(aac.ConfigError, match=f"^R: expected {expected}"):
        aac.Actor(aac.PolynomialBasis(3), R=R)


def test_the_actor_takes_r_in_the_default_dtype():
    actor = aac.Actor(aac.PolynomialBasis(3), R=torch.eye(2, dtype=torch.float32) * 2)
    assert actor.control_matrix.dtype == torch.get_default_dtype()
    torch.testing.assert_close(actor.control_matrix, -0.25 * torch.eye(2), rtol=0, atol=0)


@pytest.mark.parametrize("make, key", [
    (lambda: aac.Cost(0, 2), "n"), (lambda: aac.Cost(2, 2.5), "m"),
    (lambda: aac.ConcurrentLearningEstimator(0), "n_params"),
    (lambda: aac.ConcurrentLearningEstimator(2.5), "n_params"),
    (lambda: aac.PolynomialBasis(0), "n_inputs"), (lambda: aac.RBFBasis(-1), "n_inputs"),
    (lambda: aac.MLPBasis(0), "n_inputs"), (lambda: aac.Critic(aac.PolynomialBasis(2), gamma_c="fast"), "gamma_c"),
    (lambda: aac.Actor(aac.PolynomialBasis(2), R=torch.eye(2), gamma_a2=None), "gamma_a2"),
])
def test_sizes_and_gains_of_the_wrong_kind_are_refused_on_their_argument(make, key):
    with pytest.raises(aac.ConfigError, match=f"^{key}: expected"):
        make()


def test_a_tensor_in_an_error_is_shown_on_one_line():
    with pytest.raises(aac.ConfigError) as error:
        aac.Actor(aac.PolynomialBasis(3), R=torch.tensor([[1.0, 2.0], [0.0, 1.0]]))
    assert "\n" not in str(error.value) and str(error.value).endswith("got [[1.0, 2.0], [0.0, 1.0]]")


def test_compose_takes_one_folder_and_refuses_one_that_does_not_exist(tmp_path):
    (tmp_path / "plant").mkdir()
    (tmp_path / "plant" / "heavy_wmr.yaml").write_text("_target_: aac_torch.WheeledMobileRobot\na: 2.5\n")
    assert aac.compose("plant=heavy_wmr", config_dirs=str(tmp_path)).plant.a == 2.5
    with pytest.raises(aac.ConfigError, match="^config_dirs: expected folders of configs that exist"):
        aac.compose(config_dirs=[tmp_path / "missing"])


def test_run_together_refuses_folders_that_do_not_match_its_experiments_before_it_integrates(wmr, tmp_path):
    experiment, _ = wmr
    with pytest.raises(aac.ConfigError, match=r"^output_dirs: expected one entry per experiment \(2\)"):
        aac.run_together([experiment, experiment], output_dirs=[tmp_path / "one"])
    assert not (tmp_path / "one").exists()


def test_run_together_refuses_one_folder_for_two_experiments_before_it_integrates(wmr, tmp_path):
    """The later run would overwrite the earlier's outputs and leave its .hydra/ record mixed: the same folder
    twice, by any spelling of it, is refused before any integration."""
    experiment, _ = wmr
    expected = r"^output_dirs: expected a folder of its own for each experiment \(one is given twice\), got '.*/same'$"
    with pytest.raises(aac.ConfigError, match=expected):
        aac.run_together([experiment, experiment, experiment],
                         output_dirs=[tmp_path / "same", tmp_path / "other", tmp_path / "x" / ".." / "same"])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("changed, key", [(dict(theta=torch.ones(3)), "theta"), (dict(x0=torch.zeros(2)), "x0"),
                                          (dict(horizon=-1.0), "horizon"), (dict(horizon=math.inf), "horizon"),
                                          (dict(cost=aac.Cost(3, 3)), "cost"),
                                          # these had torch fail in CasADi's callbacks and IPOPT return a status
                                          (dict(cost=aac.Cost(2, 2)), "cost"),
                                          (dict(cost=aac.Cost(3, 2).float()), "cost"),
                                          (dict(theta=torch.tensor([1.5, 1.0], dtype=torch.float32)), "theta")])
def test_the_optimal_control_problem_refuses_arguments_that_do_not_fit_the_plant(wmr, changed, key):
    experiment, parts = wmr
    arguments = dict(plant=parts["plant"], cost=parts["cost"], x_desired=parts["x_desired"], x0=experiment.x0[0],
                     theta=parts["plant"].theta_true, horizon=5.0) | changed
    with pytest.raises(aac.ConfigError, match=f"^{key}: expected"):
        aac.solve_optimal(**arguments)


def _without(key: str):
    cfg = aac.compose("t_final=0.2")
    with open_dict(cfg):
        del cfg[key]
    return cfg


def _controller_none():
    cfg = aac.compose("t_final=0.2")
    with open_dict(cfg):
        cfg.controller = None
    return cfg


def _weights(experiment: aac.Experiment) -> torch.Tensor:
    return experiment.system.actor.initial_weights[None].clone()  # (1, N)


def _estimates(experiment: aac.Experiment) -> torch.Tensor:
    return experiment.system.estimator.theta_hat0[None].clone()  # (1, p)


def _changed(experiment: aac.Experiment, **values) -> aac.Experiment:
    """A copy of ``experiment`` with ``values`` set on it, past the checks of its construction."""
    changed = copy.copy(experiment)
    for name, value in values.items():
        setattr(changed, name, value)
    return changed


@pytest.mark.parametrize("call, key", [
    (lambda experiment: aac.run(experiment.config), "experiment"),  # the config, not what build made of it
    (lambda experiment: aac.run(None), "experiment"),
    # checked before anything is written (hparams=3 had failed in TensorBoard's writer, a folder of tb/ only left)
    (lambda experiment: aac.run(experiment, hparams=3), "hparams"),
    (lambda experiment: aac.run(experiment, resume="checkpoint.pt"), "resume"),
    (lambda experiment: aac.run(experiment, simulated=aac.run), "simulated"),
    (lambda experiment: aac.run(experiment, output_dir=3), "output_dir"),
    (lambda experiment: aac.build({}), "cfg"),
    (lambda experiment: aac.build(_without("t_final")), "t_final"),  # taken out of a composed config by hand
    (lambda experiment: aac.build(_without("dtype")), "dtype"),
    (lambda experiment: aac.build(_without("controller")), "controller"),
    (lambda experiment: aac.build(_controller_none()), "controller"),
    (lambda experiment: aac.simulate(experiment.system, experiment.x0, "1", 0.01), "t_final"),
    (lambda experiment: aac.simulate(experiment.system, experiment.x0, 0.2, "0.01"), "dt_sample"),
    (lambda experiment: aac.simulate(experiment.system, experiment.x0, 0.234, 0.007), "dt_sample"),  # no divisor
    # finer than the grid of times allows: 12 TB allocated (or a MemoryError) before the first step
    (lambda experiment: aac.simulate(experiment.system, experiment.x0, 0.2, 1e-12), "dt_sample"),
    (lambda experiment: aac.run(_changed(experiment, dt_sample=1e-10)), "dt_sample"),  # set after build
    (lambda experiment: aac.simulate(experiment.system, experiment.x0, 0.2, 0.01, solver="dopri5"), "solver"),
    (lambda experiment: aac.simulate(experiment.system, experiment.x0, 0.2, 0.01, limits=3), "limits"),
    (lambda experiment: aac.simulate(experiment.system, experiment.x0, 0.2, 0.01, progress=True), "progress"),
    (lambda experiment: aac.simulate(experiment.system, experiment.x0, 0.2, 0.01, checkpoint_every="1"),
     "checkpoint_every"),
    (lambda experiment: aac.simulate_together([]), "experiments"),
    # a frozen policy's rollout: weights (B, N), theta_hat (B, p), starts (B * E, n); a theta_hat of two rows for
    # one run's two starts had rolled the second out with the second row's estimate
    (lambda experiment: aac.rollout(experiment, _weights(experiment)[0], _estimates(experiment), experiment.x0, 0.2),
     "weights"),
    (lambda experiment: aac.rollout(experiment, _weights(experiment), _estimates(experiment).repeat(2, 1),
                                    experiment.x0.repeat(2, 1), 0.2), "theta_hat"),
    (lambda experiment: aac.rollout(experiment, _weights(experiment).repeat(2, 1), _estimates(experiment).repeat(2, 1),
                                    experiment.x0, 0.2), "starts"),
    (lambda experiment: aac.compose(["t_final=2"]), "overrides"),
])
def test_the_library_s_entry_points_name_the_argument_they_cannot_use(wmr, call, key):
    """Each was a bare TypeError, AttributeError, IndexError or OmegaConf error from deep inside."""
    experiment, _ = wmr
    with pytest.raises(aac.ConfigError, match=f"^{key}: expected "):
        call(experiment)


def test_a_rollout_of_each_run_from_several_starts_gives_one_row_per_start(wmr):
    experiment, _ = wmr
    starts = torch.cat([experiment.x0, experiment.x0 + 0.1])  # run 0's two starts, run-major
    rolled = aac.rollout(experiment, _weights(experiment), _estimates(experiment), starts, 0.2)
    assert rolled.samples["J"].shape[0] == 2 and torch.isfinite(rolled.samples["J"]).all()
    alone = aac.rollout(experiment, _weights(experiment), _estimates(experiment), starts[1:], 0.2)
    torch.testing.assert_close(rolled.samples["J"][1, -1], alone.samples["J"][0, -1], rtol=1e-6, atol=1e-9)
