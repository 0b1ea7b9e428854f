"""The framework against an independent NumPy/SciPy implementation of the same laws (benchmarks/numpy_reference.py).

Agreement is to TOLERANCE = 1e-4 (max absolute difference of the final x, Wc, Wa, theta_hat): torchdiffeq's dopri5
and scipy's RK45 are the same Dormand-Prince pair, but their step-size control and error norms differ (torchdiffeq:
max over the state's parts of the RMS; scipy: the RMS of all), so the two agree to the solver tolerance, not bitwise.
One right-hand-side evaluation and the history stack's replacement rule must agree to rounding.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import numpy_reference as ref  # noqa: E402

from aac_torch.closed_loop import State  # noqa: E402
from aac_torch.simulation import simulate  # noqa: E402

TOLERANCE = 1e-4

EXPERIMENTS = {"wmr": ["experiment=wmr_paper"], "ibvs": ["experiment=ibvs_paper"]}


def _run_both(overrides):
    prob, experiment = ref.problem_from_overrides(overrides)
    framework = simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                         experiment.solver)
    assert framework.status == "ok", framework.message
    numpy_result = ref.simulate(prob, samples=False)
    return prob, experiment, framework, numpy_result


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_one_evaluation_and_the_stack_agree_to_rounding(name):
    """The laws at one state, with a stack filled past its size (so the replacement rule acts), to 1e-10."""
    prob, experiment = ref.problem_from_overrides(EXPERIMENTS[name] + ["batch.size=3"])
    system = experiment.system
    state = system.initial_state(experiment.x0)
    stack = system.new_stack(experiment.x0.shape[0])
    loop = ref.ClosedLoop(prob)
    generator = torch.Generator().manual_seed(1)
    n, p = prob.n, prob.p
    for k in range(prob.stack_size + 8):
        scale = 1.0 + 3.0 * float(torch.rand((), generator=generator))  # some candidates more exciting than others
        regressor = scale * torch.randn(prob.batch, n, p, generator=generator)
        target = torch.randn(prob.batch, n, generator=generator)
        took = stack.offer(regressor, target, 0.1 * k)
        took_numpy = loop.stack.offer(regressor.numpy().copy(), target.numpy().copy(), 0.1 * k)
        np.testing.assert_array_equal(took.numpy(), took_numpy)
    assert stack.replacements.sum() > 0, "the replacement rule never acted"
    np.testing.assert_allclose(loop.stack.information, stack.information.numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(loop.stack.correlation, stack.correlation.numpy(), rtol=1e-12, atol=1e-12)
    # a state away from the initial one, inside the projection sets
    perturbed = State(state.x + 0.05 * torch.randn(state.x.shape, generator=generator),
                      state.Wc + 0.3 * torch.randn(state.Wc.shape, generator=generator),
                      state.Wa + 0.3 * torch.randn(state.Wa.shape, generator=generator),
                      state.Gamma * 0.7, state.theta_hat * 1.1, state.J + 1.0, state.hidden)
    t = 0.37
    rates = system.rates(torch.tensor(t, dtype=torch.float64), perturbed, stack)
    y = loop.pack([perturbed.x, perturbed.Wc, perturbed.Wa, perturbed.Gamma, perturbed.theta_hat, perturbed.J])
    numpy_rates = loop.unpack(loop.rhs(t, y.numpy() if isinstance(y, torch.Tensor) else y))
    names = ["x", "Wc", "Wa", "Gamma", "theta_hat", "J"]
    for name_, mine, theirs in zip(names, numpy_rates, rates):
        np.testing.assert_allclose(mine, theirs.numpy(), rtol=1e-10, atol=1e-12, err_msg=name_)


@pytest.mark.parametrize("overrides", [["experiment=wmr_paper", "t_final=2.5"],
                                       ["experiment=ibvs_paper", "t_final=2.5"],
                                       ["experiment=wmr_paper", "t_final=2.5", "batch.size=4"]],
                         ids=["wmr", "ibvs", "wmr-batch4"])
def test_short_runs_agree(overrides):
    """2.5 s: the stack fills (20 points at 0.1 s) and finite excitation switches the theta law on both sides."""
    prob, experiment, framework, numpy_result = _run_both(overrides)
    assert framework.stack.full and loop_full(numpy_result)
    differences = ref.max_differences(numpy_result.final, ref.framework_final(framework))
    assert max(differences.values()) <= TOLERANCE, differences


def loop_full(result) -> bool:
    return result.stack.count >= result.stack.size


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_paper_runs_agree(name):
    """The whole paper experiment (WMR 20 s, IBVS with constant depth 30 s): final x, Wc, Wa, theta_hat to 1e-4."""
    prob, experiment, framework, numpy_result = _run_both(EXPERIMENTS[name])
    differences = ref.max_differences(numpy_result.final, ref.framework_final(framework))
    assert max(differences.values()) <= TOLERANCE, differences
    # both stacks took the same decisions
    np.testing.assert_array_equal(numpy_result.stack.replacements, framework.stack.replacements.numpy())
