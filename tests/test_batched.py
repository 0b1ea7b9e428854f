"""Experiments that differ only in numbers as one batched integration (aac_torch/per_run.py, aac_torch/batched.py):
each run of the batch is the run of its experiment alone."""

import math

import pytest
import torch

import aac_torch as aac
from aac_torch import batched
from aac_torch.per_run import PerRunSettings

HORIZON = "t_final=1"
# counts and times that are the batch's, not a run's own
BATCH_OWN = {"wall_time_s", "nfe", "timings"}


def worst_difference(first, second, path="metrics"):
    """The largest absolute difference between two metrics trees over their numbers (equal elsewhere), skipping
    the batch's own counts; an AssertionError names the first key whose structure or text differs."""
    if isinstance(first, dict):
        assert set(first) == set(second), path
        return max([worst_difference(first[k], second[k], f"{path}.{k}") for k in first if k not in BATCH_OWN],
                   default=0.0)
    if isinstance(first, list):
        assert len(first) == len(second), path
        return max([worst_difference(a, b, path) for a, b in zip(first, second)], default=0.0)
    if isinstance(first, float) and isinstance(second, float):
        if math.isnan(first) and math.isnan(second):
            return 0.0
        return abs(first - second)
    assert first == second, (path, first, second)
    return 0.0


def built(*overrides):
    return aac.build(aac.compose(HORIZON, "output.figures=false", *overrides))


# one sweep per kind of per-run value, three jobs each: the laws' gains, bounds and initial values, the probes, the
# plants' true parameters, the initial state, the cost's weights, the actuator's bounds, the disturbances, the noise
# level, bandwidth and realisation (a seed each); and an unused seed
SWEEPS = {
    "critic and actor gains": [[], ["critic.gamma_c=5", "actor.gamma_a2=20"], ["critic.gamma_c=20", "seed=4"]],
    "critic bound and Gamma(0)": [[], ["critic.c2=50", "critic.c1=2"], ["critic.c2=200", "critic.weight_bound=1.5"]],
    "estimator": [[], ["estimator.k_cl=10", "estimator.theta_hat0=[2,2]"],
                  ["estimator.gamma_theta=0.1", "estimator.sigma2=0.5", "estimator.theta_max=[5,5]"]],
    "probe": [[], ["probing.amplitude=0.1"], ["probing.amplitude=0.02", "probing.decay=0.2"]],
    "sines probe": [["probing=sines", "probing.t_off=0.8"],
                    ["probing=sines", "probing.t_off=0.5", "probing.amplitudes=0.2"],
                    ["probing=sines", "probing.t_off=0.8", "probing.frequencies=[1.5,2.0,4.1]", "probing.decay=0.3",
                     "probing.phases=[0,1,2]"]],
    "plant and start": [[], ["plant.a=1.2", "x0=[1.5,1.0,0.5]"], ["plant.b=0.7", "critic.initial_weights=0.5"]],
    "image depths": [["experiment=ibvs_paper", "t_final=0.5"], ["experiment=ibvs_paper", "t_final=0.5",
                                                                "plant.inverse_depth=0.7"],
                     ["experiment=ibvs_paper", "t_final=0.5", "plant.inverse_depth=0.3", "critic.gamma_c=5"]],
    "cost weights": [[], ["cost.R=2.0"], ["cost.R=[[1.0,0.3],[0.3,0.5]]", "cost.Q=[1,2,3]"]],
    "extrapolation": [["learning=extrapolated"], ["learning=extrapolated", "learning.eta_c2=5", "learning.nu=2"],
                      ["learning=extrapolated", "learning.eta_a1=5", "learning.beta=0.5", "learning.eta_c1=0.5",
                       "cost.R=0.5"]],  # the points' controls at each run's R
    "actuator bounds": [["actuator=clip", "actuator.bound=0.5"], ["actuator=clip", "actuator.bound=[0.3,2.0]"],
                        ["actuator=clip", "actuator.bound=1.0"]],
    "disturbance sines": [["disturbance=sines"], ["disturbance=sines", "disturbance.signal.amplitudes=0.3"],
                          ["disturbance=sines", "disturbance.signal.frequencies=2.0", "disturbance.signal.phases=0.5"]],
    "disturbance step": [["disturbance=step", "disturbance.signal.time=0.3"],
                         ["disturbance=step", "disturbance.signal.time=0.3", "disturbance.signal.value=0.3"],
                         ["disturbance=step", "disturbance.signal.time=0.6"]],
    "noise": [["measurement=noise", "disturbance=noise"], ["measurement=noise", "disturbance=noise", "seed=2"],
              ["measurement=noise", "measurement.std=0.05", "disturbance=noise", "disturbance.signal.std=0.1",
               "measurement.bandwidth=20"]],
}


@pytest.mark.parametrize("sweep", list(SWEEPS), ids=list(SWEEPS))
def test_each_run_of_a_batch_is_its_experiment_alone(sweep):
    jobs = SWEEPS[sweep]
    experiments = [built(*job) for job in jobs]
    (group,) = batched.groups(experiments)
    assert group.members == [0, 1, 2] and group.alone is None
    together = batched.run_together(experiments)
    alone = [aac.run(built(*job)) for job in jobs]
    assert [result.metrics["status"] for result in together] == ["ok"] * 3
    for one, other in zip(together, alone):
        assert worst_difference(one.metrics, other.metrics) <= 1e-9
        for key, values in other.trajectory.items():
            assert torch.allclose(torch.as_tensor(one.trajectory[key]), torch.as_tensor(values), rtol=0, atol=1e-9), key
    # the runs differ: the per-run values took effect
    assert len({round(result.metrics["cost"][0], 9) for result in together}) == 3


def test_what_splits_a_sweep_and_why():
    experiments = [built(), built("seed=3"), built("basis=rbf"), built("solver.per_run=false"),
                   built("batch.size=2"), built("estimator.stack_size=10"), built("critic.gamma_c=2")]
    found = {tuple(group.members): group for group in batched.groups(experiments)}
    assert set(found) == {(0, 1, 6), (2,), (3,), (4,), (5,)}  # a seed that nothing random reads splits nothing
    assert found[(2,)].apart.startswith("system.basis (PolynomialBasis against RBFBasis)")
    assert "solver.per_run" in found[(3,)].alone and "batch.size" in found[(4,)].alone
    assert found[(5,)].apart == "system.estimator.stack_size (the history stack's size is the batch's)"


def test_what_keeps_the_extrapolation_s_points_and_a_noise_s_shape_apart_is_said():
    experiments = [built("learning=extrapolated", "measurement=noise"),
                   built("learning=extrapolated", "measurement=noise", "learning.points.seed=7"),
                   built("learning=extrapolated", "measurement=noise", "measurement.components=8")]
    found = {tuple(group.members): group for group in batched.groups(experiments)}
    assert set(found) == {(0,), (1,), (2,)}
    assert found[(1,)].apart == ("system.extrapolation.points.offsets (the extrapolation's points are the batch's, "
                                 "one set for every run)")
    assert found[(2,)].apart.startswith("system.measurement.components (a noise's count of cosines is the batch's")


def test_a_batch_merged_under_another_default_dtype_keeps_each_run_s_numbers():
    from aac_torch.torch_settings import default_dtype  # noqa: PLC0415

    experiments = [built(), built("plant.a=1.2"), built("experiment=ibvs_paper"),
                   built("experiment=ibvs_paper", "plant.inverse_depth=0.7")]
    with default_dtype(torch.float32):  # a script's default, not the runs' float64
        wmr, ibvs = batched.merge(experiments[:2]), batched.merge(experiments[2:])
    assert wmr.system.plant.theta_true.dtype == torch.float64 and wmr.system.plant.theta_true[1, 0].item() == 1.2
    depths = ibvs.system.plant.initial_inverse_depth
    assert depths.dtype == torch.float64 and depths[1].tolist() == [0.7] * depths.shape[1]


def test_a_run_that_diverges_in_a_batch_is_run_alone():
    runaway = ["estimator.k_cl=0", "critic.initial_weights=-5", "actor.initial_weights=-10"]  # away at t = 1.26 s
    jobs = [["t_final=2"], ["t_final=2", *runaway]]
    experiments = [built(*job) for job in jobs]
    assert len(batched.groups(experiments)) == 1
    together = batched.run_together(experiments)
    alone = [aac.run(built(*job)) for job in jobs]
    assert [result.metrics["status"] for result in together] == ["ok", "diverged"]
    for one, other in zip(together, alone):
        assert worst_difference(one.metrics, other.metrics) <= 1e-9


class Gains(PerRunSettings, torch.nn.Module):
    per_run_settings = ("gain", "bounds")

    def __init__(self):
        super().__init__()
        self.gain = 2.0
        self.register_buffer("bounds", torch.tensor([1.0, 2.0]))


def test_per_run_settings_lay_out_for_the_rows_being_evaluated():
    module = Gains()
    rows = torch.zeros(6, 2)
    assert module.per_row("gain", rows) == 2.0  # shared: the float itself, the single run's arithmetic unchanged
    assert module.per_rows("gain", 6) == 2.0 and module.per_rows("bounds", 6) is module.bounds
    module.set_per_run("gain", torch.tensor([1.0, 3.0]))
    module.set_per_run("bounds", torch.tensor([[1.0, 2.0], [3.0, 4.0]]))
    # six rows of two runs: run-major, three instants each
    assert module.per_row("gain", rows).flatten().tolist() == [1.0, 1.0, 1.0, 3.0, 3.0, 3.0]
    assert module.per_row("bounds", rows)[:, 1].tolist() == [2.0, 2.0, 2.0, 4.0, 4.0, 4.0]
    assert module.per_rows("gain", 6).tolist() == [1.0, 1.0, 1.0, 3.0, 3.0, 3.0]  # by a count of rows (a signal's)
    with module.for_runs(torch.tensor([1])):
        assert module.per_row("gain", torch.zeros(1, 2)).flatten().tolist() == [3.0]
        assert module.bounds.tolist() == [[3.0, 4.0]]
    assert module.gain.tolist() == [1.0, 3.0] and module.bounds.shape == (2, 2)


def test_per_run_settings_refuse_what_they_do_not_hold():
    module = Gains()
    with pytest.raises(ValueError, match="not a per-run setting"):
        module.set_per_run("other", torch.ones(2))
    with pytest.raises(ValueError, match=r"shape \(B, \*\(2,\)\)"):
        module.set_per_run("bounds", torch.ones(2))


def test_run_together_writes_each_experiment_s_own_folder(tmp_path):
    jobs = [["critic.gamma_c=5"], ["critic.gamma_c=20"]]
    folders = [tmp_path / "a", tmp_path / "b"]
    results = aac.run_together([built(*job) for job in jobs], output_dirs=folders)
    for folder, result in zip(folders, results):
        again = aac.load_run(folder)
        assert again.metrics["cost"] == result.metrics["cost"] and again.metrics["batch_size"] == 1
        assert again.config.critic.gamma_c == result.config.critic.gamma_c
        assert (folder / "trajectory.npz").is_file() and (folder / "tb").is_dir()
    assert results[0].metrics["cost"] != results[1].metrics["cost"]


def test_functions_are_compared_with_what_they_hold():
    def scaled(gain):
        return lambda xbar: gain * (xbar * xbar).sum(dim=-1)

    first, same, other = (batched._canonical(scaled(gain)) for gain in (1.0, 1.0, 2.0))
    assert first == same and first != other
    method = [batched._canonical(torch.nn.Softplus(beta=beta).forward) for beta in (1.0, 1.0, 2.0)]
    assert method[0] == method[1] and method[0] != method[2]  # a bound method: with what it is bound to
