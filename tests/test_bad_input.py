"""Bad input through the real CLI: exit code 2, one line on stderr that names the key, never a traceback."""

import pytest

BAD_INPUTS = [
    (["cost.R=[[1,0],[0,-1]]"], "cost.R", "positive definite"),
    (["cost.R=[[1,2],[0,1]]"], "cost.R", "symmetric"),
    (["cost.Q=[1,-1,1]"], "cost.Q", "positive semidefinite"),
    (["x0=[1,2]"], "x0", "3 finite numbers"),
    (["x_d=[0,0,0,0]"], "x_d", "3 finite numbers"),
    (["estimator.theta_hat0=[1,2,3]"], "estimator.theta_hat0", "2 values"),
    (["estimator.theta_min=[1,1,1]"], "estimator.theta_min", "2 values"),
    (["estimator.theta_hat0=[50,1]"], "estimator.theta_hat0", "inside"),
    (["estimator.theta_min=[-1,0.1]"], "estimator.theta_min", "excludes zero"),
    (["critic.initial_weights=[1,2,3]"], "critic.initial_weights", "6 weights"),
    (["actor.initial_weights=[1,2]"], "actor.initial_weights", "6 weights"),
    (["critic.gamma_c=0"], "critic.gamma_c", "positive"),
    (["actor.gamma_a2=-1"], "actor.gamma_a2", "positive"),
    (["estimator.gamma_theta=0"], "estimator.gamma_theta", "positive"),
    (["t_final=0"], "t_final", "positive"),
    (["estimator.stack_size=0"], "estimator.stack_size", "an integer in [1,"),
    (["estimator.derivative_step=-1e-3"], "estimator.derivative_step", "positive"),
    (["solver.rtol=0"], "solver.rtol", "positive"),
    (["dtype=float32", "solver=dopri8"], "solver.rtol", "at least 1.2e-08 (a tenth of float32's resolution"),
    (["solver.rtol=1e-18"], "solver.rtol", "at least 2.2e-17 (a tenth of float64's resolution"),
    (["solver.atol=1e-300"], "solver.atol", "at least 1.5e-154 (the error norm squares error / atol"),
    (["dtype=float32", "solver.atol=1e-30"], "solver.atol", "at least 1.1e-19 (the error norm squares"),
    # the samples (and metrics.json's numbers, taken at the last) stopped at 1 s of a 1.99 s run, saying t_final 1
    (["t_final=1.99", "dt_sample=1"], "dt_sample", "a sampling interval that divides t_final = 1.99 s"),
    (["experiment=ibvs_paper", "plant=wmr"], "x0_pixels", "null for a plant that is not an image-based visual servo"),
    (["solver.method=leapfrog"], "solver.method", "one of"),
    (["solver=rk4", "solver.compile=true"], "solver.compile", "adaptive method"),
    (["solver.continued=false", "solver.compile=true"], "solver.compile", "continued: true"),
    (["batch.size=0"], "batch.size", "an integer in [1,"),
    (["threads=-1"], "threads", "auto or an integer in [0, 1024]"),
    (["batch=monte_carlo", "batch.theta=[[1,2]]"], "batch.theta", "2 pairs [low, high]"),
    (["batch.x0=uniform"], "batch.x0", "one of"),
    (["limits.error_ratio=0"], "limits.error_ratio", "positive"),
    (["experiment=ibvs_paper", "x0_pixels=[[50,50],[100,50],[100,100],[50,1200]]"], "x0_pixels", "inside"),
    (["experiment=ibvs_paper", "plant.inverse_depth=-0.5"], "plant.inverse_depth", "positive"),
    (["experiment=ibvs_paper", "plant.depth_model=elastic"], "plant.depth_model", "one of"),
    # values that were never checked (they crashed, or ran and "diverged"); the rest of that class goes through the
    # library in tests/test_config_values.py, every key
    (["critic.gamma_c=inf"], "critic.gamma_c", "finite"),
    (["t_final=inf"], "t_final", "finite"),
    (["seed=100000000000000000000000"], "seed", "64"),
    (["threads=100000"], "threads", "[0, 1024]"),
    (["plant.a=nan"], "plant.a", "finite"),
    (["batch.size=1000000000"], "batch.size", "fits in memory"),
    (["experiment=wmr_paper", "controller=classic_ibvs"], "controller.policy", "image-based"),
    # the optimality keys (docs/optimality.md)
    (["optimal.intervals=0"], "optimal.intervals", "an integer in [1,"),
    (["optimal.grading=0.5"], "optimal.grading", "a ratio in [1,"),
    (["optimal.long_horizon=-1"], "optimal.long_horizon", "positive"),
    (["optimal.long_horizon=5"], "optimal.long_horizon", "longer than t_final = 20 s"),
    (["optimal.tolerance=0"], "optimal.tolerance", "positive"),
    (["optimal.tolerance=1e-300"], "optimal.tolerance", "a tolerance in [1e-14, 1)"),
    (["evaluate.x0=[[1,2]]"], "evaluate.x0", "3 finite numbers"),
    (["evaluate.x0=[1,2,3]"], "evaluate.x0", "each a list"),
    (["cost.optimal_value=[1,2]"], "cost.optimal_value", "6 weights"),
    (["cost.optimal_value={_target_:math.nonexistent}"], "cost.optimal_value._target_", "importable"),
    (["cost.optimal_value={_target_:builtins.abs}"], "cost.optimal_value", "of shape (B,)"),
    # found by a sweep of probes over every key: a ZeroDivisionError, a bare ValueError or TypeError, exit 1
    (["controller.sample_period=inf"], "controller.sample_period", "null or a period"),
    (["controller.policy=bogus"], "controller.policy", "a config node with a _target_"),
    (["controller.policy=5"], "controller.policy", "a config node with a _target_"),
    (["critic.gamma_c=${bogus}"], "critic.gamma_c", "InterpolationKeyError"),
    (["critic.gamma_c=${critic.gamma_c}"], "critic.gamma_c", "Recursive interpolation"),
    (["x0=[true,false,true]"], "x0", "a list of 3 numbers"),  # torch reads true as 1.0
    (["cost.Q=true"], "cost.Q", "a number, a list of 3"),
    (["cost.R=[true,true]"], "cost.R", "a number, a list of 2"),
    (["batch.size=2", "batch.spread=true"], "batch.spread", "a non-negative number"),
    (["probing=sines", "probing.amplitudes=true"], "probing.amplitudes", "a number, a list"),
    (["experiment=linear_optimal", "plant.B0=[[true,false],[false,true]]"], "plant.B0", "an n x m matrix"),
    (["output.figures=sometimes"], "output.figures", "true, false or auto"),
    (["output.figures=1"], "output.figures", "true, false or auto"),
    (["-m", "critic.gamma_c=5,10", "hydra.sweep.subdir=same"], "hydra.sweep.subdir", "differs per job"),
    (["--cfg", "job", "--package", "bogus"], "--package", "a node of the composed config"),  # Hydra's line, exit 1
    (["-c", "job", "-p", "critic.bogus", "t_final=2"], "--package", "got 'critic.bogus'"),
    (["--cfg", "hydra", "--package", "critic"], "--package", "a node of Hydra's config"),  # Hydra's line, exit 1
    (["--cfg", "all", "-p", "hydra.bogus"], "--package", "got 'hydra.bogus'"),
    (["--cfg", "job", "-p", "critic.gamma_c.x"], "--package", "got 'critic.gamma_c.x'"),  # under a leaf
    (["--cfg", "job", "-p", "box.x", "+box=???"], "--package", "got 'box.x'"),  # under a missing value: a traceback
]


THROUGH_A_PROCESS = {"cost.R", "critic.gamma_c", "t_final", "batch.size", "controller.policy"}  # the others in-process


@pytest.mark.parametrize("overrides, key, expected", BAD_INPUTS, ids=[case[1] + ":" + case[0][-1] for case in BAD_INPUTS])
def test_bad_input_is_one_line_naming_the_key(request, overrides, key, expected):
    """Through ``python -m aac_torch`` for a few keys, and for the rest through the CLI's code in this process (the
    same lines and exit code, without an interpreter's start for each)."""
    run = request.getfixturevalue("aac_run" if key in THROUGH_A_PROCESS else "aac_cli")
    line = run(*overrides).config_error_line()
    assert f"{key}: expected" in line and expected in line, line


@pytest.mark.parametrize("overrides", [["+camera.focal_length=1"], ["plant=[1]"]], ids=["null node", "group as a list"])
def test_overrides_that_hydra_cannot_apply_are_a_config_error_not_a_traceback(aac_cli, overrides):
    """OmegaConf's AssertionError (a key added under a null node) and a TypeError of Hydra's defaults list came out
    as tracebacks, exit 1."""
    line = aac_cli(*overrides).config_error_line()
    assert "the config does not compose" in line, line


def test_a_later_job_whose_folder_cannot_be_made_is_a_config_error_not_a_traceback(aac_run):
    """Job 1's folder name (its overrides) is longer than a file name may be: job 0 has run; the sweep stops with
    one line on hydra.sweep.subdir (before, OSError's traceback, exit 1)."""
    line = aac_run("-m", "+note=a," + "a" * 300, "t_final=0.1", "output.figures=false",
                   "output.tensorboard=false").config_error_line()
    assert line.startswith("aac-run: config error: hydra.sweep.subdir: expected a folder that can be made"), line
    assert "File name too long" in line, line


@pytest.mark.parametrize("arguments, shown", [(["--cfg", "job", "--package", "critic"], "gamma_c: 10.0"),
                                              (["--cfg=job", "-p", "actuator", "actuator=clip"], "bound:"),
                                              (["-c", "job", "-p", "_global_"], "t_final:"),
                                              (["--cfg", "job", "-p", "critic.gamma_c"], "10.0"),
                                              (["--cfg", "hydra", "-p", "hydra.job"], "chdir: false"),
                                              (["--cfg", "all", "-p", "hydra.run.dir", "t_final=2"], "runs/"),
                                              (["--cfg", "all", "-p", "actor"], "gamma_a:")],
                         ids=["node", "node of an option", "global", "a value", "Hydra's node", "an unresolved value",
                              "a node of all"])
def test_a_package_that_exists_is_shown_as_hydra_shows_it(aac_cli, arguments, shown):
    """The check of --package refuses only a key that the config shown lacks (the composed one, Hydra's or both): a
    node that is there is printed as Hydra prints it, exit 0."""
    result = aac_cli(*arguments)
    assert result.returncode == 0, result.stderr
    assert shown in result.stdout and not result.stderr.strip(), result.stdout + result.stderr
