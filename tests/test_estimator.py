"""The concurrent-learning estimator: history stack, the CL law against its exact solution, switching, projection."""

import math

import pytest
import torch
from torchdiffeq import odeint

from aac_torch.errors import ConfigError
from aac_torch.learning import ConcurrentLearningEstimator, HistoryStack
from aac_torch.learning.derivatives import STENCILS
from aac_torch.learning.history_stack import smallest_eigenvalue
from aac_torch.plants import WheeledMobileRobot


def estimator(**overrides):
    settings = dict(n_params=2, gamma_theta=0.5, k_cl=2.0, sigma2=0.3, theta_hat0=[1.0, 0.5], theta_min=0.01,
                    theta_max=10.0, stack_size=4, dt_stack=0.1)
    settings.update(overrides)
    return ConcurrentLearningEstimator(**settings)


def random_points(plant, count, generator):
    x = torch.randn(count, 1, 3, generator=generator)
    u = torch.randn(count, 1, 2, generator=generator)
    return [plant.lip_regressor(x[k], u[k]) for k in range(count)]


def test_stack_replacement_never_lowers_lambda_min():
    plant, generator = WheeledMobileRobot(), torch.Generator().manual_seed(3)
    stack = HistoryStack(size=3, batch_size=1, n=3, p=2, dtype=torch.float64, device="cpu", threshold=1e-3)
    history = []
    for k, (regressor, drift) in enumerate(random_points(plant, 200, generator)):
        stack.offer(regressor * (0.2 + k / 50), regressor @ plant.theta_true, float(k))
        history.append(float(stack.lambda_min))
    assert stack.full and stack.replacements.item() > 0
    assert all(b >= a for a, b in zip(history, history[1:]))
    # the sums the law uses are those of the points held
    expected = sum(r.T @ r for r in stack.regressors[0])
    torch.testing.assert_close(stack.information[0], expected)


def test_stack_rejects_a_candidate_that_would_lower_lambda_min():
    stack = HistoryStack(size=2, batch_size=1, n=2, p=2, dtype=torch.float64, device="cpu", threshold=1e-3)
    stack.offer(torch.eye(2)[None] * 2, torch.zeros(1, 2), 0.0)
    stack.offer(torch.eye(2)[None] * 2, torch.zeros(1, 2), 1.0)
    before = stack.information.clone()
    assert not stack.offer(torch.tensor([[[0.1, 0.0], [0.0, 0.0]]]), torch.zeros(1, 2), 2.0).item()
    torch.testing.assert_close(stack.information, before, rtol=0, atol=0)


def test_cl_law_matches_its_exact_solution_and_converges_to_theta():
    """With exact data and no gradient term, th_tilde(t) = expm(-k_cl gamma_th S t) th_tilde(0)."""
    plant, generator = WheeledMobileRobot(a=1.7, b=0.8), torch.Generator().manual_seed(0)
    est = estimator()
    stack = est.new_stack(batch_size=1, n=3)
    for regressor, drift in random_points(plant, 4, generator):
        stack.offer(regressor, regressor @ plant.theta_true, 0.0)
    assert est.excited(stack).item()
    x = torch.zeros(1, 3)
    y, zeros = plant.regressor(x), torch.zeros(1, 3)
    rate = lambda t, th: est.rate(th, y, torch.zeros(1, 2), zeros, stack)  # noqa: E731
    times = torch.tensor([0.0, 0.2, 30.0])
    solution = odeint(rate, est.initial_state(1), times, rtol=1e-11, atol=1e-13)
    decay = torch.linalg.matrix_exp(-est.k_cl * est.gamma_theta * stack.information[0] * 0.2)
    expected = plant.theta_true - decay @ (plant.theta_true - est.theta_hat0)
    torch.testing.assert_close(solution[1, 0], expected, rtol=0, atol=1e-9)
    torch.testing.assert_close(solution[2, 0], plant.theta_true, rtol=0, atol=1e-9)


def test_sigma_modification_before_finite_excitation():
    est = estimator(fe_threshold=1e-3)
    stack = est.new_stack(batch_size=1, n=3)
    theta = torch.tensor([[2.0, 3.0]])
    plant = WheeledMobileRobot()
    x = torch.tensor([[0.0, 0.0, 0.3]])
    value_gradient, u_hat = torch.tensor([[1.0, 2.0, -1.0]]), torch.tensor([[0.5, 2.0]])
    assert not est.excited(stack).item()
    rate = est.rate(theta, plant.regressor(x), u_hat, value_gradient, stack)
    # gradient term: Y^T (u kron p) = (u1 (p1 cos psi + p2 sin psi), u2 p3)
    gradient = torch.tensor([[0.5 * (math.cos(0.3) + 2 * math.sin(0.3)), 2.0 * -1.0]])
    torch.testing.assert_close(rate, 0.5 * gradient - 0.3 * theta, rtol=0, atol=1e-14)
    # the gradient term equals d/dtheta of Wc^T phi' g(x, theta) u_hat (the autograd Jacobian)
    th = theta.clone().requires_grad_(True)
    vdot = (value_gradient[:, :, None] * plant.gain(x, th) * u_hat[:, None, :]).sum()
    torch.testing.assert_close(torch.autograd.grad(vdot, th)[0], gradient, rtol=0, atol=1e-14)


def test_projection_keeps_theta_hat_in_its_box_against_a_strong_push():
    est = estimator(theta_min=[0.5, 0.5], theta_max=[2.0, 2.0], sigma2=50.0)
    stack = est.new_stack(batch_size=1, n=3)  # empty: the sigma term drives theta_hat to zero
    plant = WheeledMobileRobot()
    rate = lambda t, th: est.rate(th, plant.regressor(torch.zeros(1, 3)), torch.zeros(1, 2),  # noqa: E731
                                  torch.zeros(1, 3), stack)
    solution = odeint(rate, torch.tensor([[1.0, 1.5]]), torch.linspace(0, 10, 20), rtol=1e-9, atol=1e-12)
    assert solution.min() >= 0.5 - 1e-9
    assert solution[-1].max() < 0.52


@pytest.mark.parametrize("name, order", [("central", 2), ("five_point", 4), ("backward", 2)])
def test_derivative_stencils_have_their_order(name, order):
    stencil = STENCILS[name]
    assert stencil.order == order

    def error(h):
        t = 0.7 + torch.tensor(stencil.offsets) * h
        samples = torch.stack([torch.sin(t), torch.cos(3 * t)], dim=-1)[:, None, :]
        return (stencil.estimate(samples, h)[0] - torch.tensor([math.cos(0.7), -3 * math.sin(2.1)])).abs().max()

    ratio = error(2e-2) / error(1e-2)
    assert 2 ** order * 0.8 < ratio < 2 ** order * 1.25


@pytest.mark.parametrize("overrides, key", [
    (dict(derivative="spline"), "derivative"),
    (dict(theta_hat0=[1.0, 500.0]), "theta_hat0"),
    (dict(theta_min=[1.0, 1.0], theta_max=[0.5, 2.0]), "theta_min"),
    (dict(theta_hat0=[1.0, 1.0, 1.0]), "theta_hat0"),
    (dict(stack_size=0), "stack_size"),
    (dict(gamma_theta=0.0), "gamma_theta"),
    (dict(dt_stack=1e-3), "dt_stack"),
])
def test_bad_settings_name_the_argument(overrides, key):
    with pytest.raises(ConfigError, match=f"^{key}: expected"):
        estimator(**overrides)


def test_finite_excitation_is_judged_per_run_and_again_after_each_stack_change():
    """The test lambda_min > fe_threshold is kept between stack changes; the law uses the CL term on the excited runs
    and the sigma modification on the others, in a batch where only some are excited."""
    plant, generator = WheeledMobileRobot(), torch.Generator().manual_seed(5)
    est = estimator(fe_threshold=1e-3)
    stack = est.new_stack(batch_size=3, n=3)
    theta = torch.tensor([[2.0, 3.0], [1.0, 0.5], [0.4, 0.9]])
    regressor, u_hat, value_gradient = plant.regressor(torch.zeros(3, 3)), torch.zeros(3, 2), torch.zeros(3, 3)
    assert est.excited(stack).tolist() == [False] * 3
    torch.testing.assert_close(est.rate(theta, regressor, u_hat, value_gradient, stack), -0.3 * theta)
    points = [plant.lip_regressor(torch.randn(3, 3, generator=generator), torch.randn(3, 2, generator=generator))[0]
              for _ in range(2)]
    for k, calY in enumerate(points):
        calY[2] = 0.0  # run 2 records nothing exciting
        stack.offer(calY, calY @ plant.theta_true, float(k))
        assert est.excited(stack).tolist() == [bool(v > 1e-3) for v in stack.lambda_min]  # judged afresh
    assert est.excited(stack).tolist() == [True, True, False]
    concurrent = est.k_cl * est.gamma_theta * (stack.correlation - (stack.information @ theta[:, :, None])[..., 0])
    expected = torch.cat([concurrent[:2], -0.3 * theta[2:]])
    torch.testing.assert_close(est.rate(theta, regressor, u_hat, value_gradient, stack), expected, rtol=0, atol=1e-14)


@pytest.mark.parametrize("p", [1, 2, 3])
def test_smallest_eigenvalue_is_eigvalsh_s(p):
    """The closed forms for p <= 2 against LAPACK, on symmetric matrices from well to badly conditioned (1e-8)."""
    generator = torch.Generator().manual_seed(p)
    basis = torch.linalg.qr(torch.randn(500, p, p, generator=generator, dtype=torch.float64)).Q
    spectrum = torch.rand(500, p, generator=generator, dtype=torch.float64) * torch.logspace(-8, 2, 500)[:, None]
    matrices = basis @ torch.diag_embed(spectrum) @ basis.transpose(1, 2)
    matrices = 0.5 * (matrices + matrices.transpose(1, 2))
    expected = torch.linalg.eigvalsh(matrices)[:, 0]
    scale = matrices.flatten(1).abs().max(dim=1).values
    assert ((smallest_eigenvalue(matrices) - expected).abs() <= 1e-14 * scale).all()


def test_best_swap_of_the_kept_sums_equals_that_of_a_fresh_stack():
    """A full stack keeps its sums without each slot until it changes: its best_swap after swaps equals that of a
    stack rebuilt from its points."""
    generator = torch.Generator().manual_seed(3)
    stack = HistoryStack(4, 5, 3, 2, torch.float64, "cpu", threshold=1e-3)
    for k in range(12):
        regressor = torch.randn(5, 3, 2, generator=generator, dtype=torch.float64)
        stack.offer(regressor, torch.randn(5, 3, generator=generator, dtype=torch.float64), 0.1 * k)
        fresh = HistoryStack(4, 5, 3, 2, torch.float64, "cpu", threshold=1e-3)
        fresh.load_state_dict(stack.state_dict())
        fresh._without = None
        probe = torch.randn(5, 3, 2, generator=generator, dtype=torch.float64)
        for kept, rebuilt in zip(stack.best_swap(probe), fresh.best_swap(probe)):
            assert torch.equal(kept, rebuilt)


def test_offers_to_some_runs_of_a_full_stack_equal_the_same_offers_to_all():
    """offer_rows, the offer to the runs that reached a recording (each run's own, in a window), leaves every run's
    points and sums exactly as the offer to the whole batch with the others not offered; a frozen run's full stack
    takes nothing."""
    generator = torch.Generator().manual_seed(7)
    draw = lambda *shape: torch.randn(*shape, generator=generator, dtype=torch.float64)  # noqa: E731
    threshold = torch.full((6,), 1e-3, dtype=torch.float64)
    whole, some = (HistoryStack(3, 6, 3, 2, torch.float64, "cpu", threshold=threshold) for _ in range(2))
    for k in range(3):  # filling: every run appends
        regressor, target = draw(6, 3, 2), draw(6, 3)
        whole.offer(regressor, target, 0.1 * k)
        some.offer(regressor, target, 0.1 * k)
    with pytest.raises(ValueError, match="not full"):
        HistoryStack(3, 6, 3, 2, torch.float64, "cpu", threshold=1e-3).offer_rows(torch.arange(2), draw(2, 3, 2),
                                                                                  draw(2, 3), 0.0)
    taken = 0
    for k in range(3, 40):
        runs = torch.randperm(6, generator=generator)[:3].sort().values
        offered = torch.zeros(6, dtype=torch.bool)
        offered[runs] = True
        regressor, target = draw(6, 3, 2), draw(6, 3)
        took_whole = whole.offer(regressor, target, 0.1 * k, offered=offered)
        before = some.lambda_min
        kept = before.clone()
        took_some = some.offer_rows(runs, regressor[runs], target[runs], torch.full((3,), 0.1 * k))
        assert torch.equal(before, kept)  # a sample that holds the earlier lambda_min keeps it
        assert torch.equal(took_whole[runs], took_some) and not took_whole[~offered].any()
        taken += int(took_some.sum())
        for name in ("regressors", "targets", "times", "replacements", "information", "correlation", "lambda_min",
                     "excited", "_without"):
            torch.testing.assert_close(getattr(some, name), getattr(whole, name), rtol=0, atol=0, equal_nan=True,
                                       msg=name)
        assert (whole.every_excited, whole.any_excited) == (some.every_excited, some.any_excited)
    assert taken > 5  # the stacks did change
