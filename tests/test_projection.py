import pytest
import torch
from torchdiffeq import odeint

from aac_torch.learning import projection
from aac_torch.learning.projection import project_ball, project_box


def test_ball_projection_is_inactive_inside_and_stops_outward_motion_at_the_radius():
    torch.manual_seed(0)
    inside = torch.randn(8, 5)
    inside = 0.5 * inside / inside.norm(dim=-1, keepdim=True)
    rate = torch.randn(8, 5)
    torch.testing.assert_close(project_ball(inside, rate, radius=1.0), rate, rtol=0, atol=0)
    on_sphere = inside * 2.0
    projected = project_ball(on_sphere, on_sphere.clone(), radius=1.0)  # purely outward rate
    assert (projected * on_sphere).sum(dim=-1).abs().max() < 1e-12


def test_ball_projection_keeps_an_integrated_estimate_inside():
    drive = torch.tensor([[3.0, -1.0, 2.0]])
    solution = odeint(lambda t, w: project_ball(w, drive.expand_as(w), radius=2.0), torch.zeros(1, 3),
                      torch.linspace(0, 10, 50), rtol=1e-9, atol=1e-11)
    assert solution.norm(dim=-1).max() <= 2.0 * (1 + 1e-8)
    assert solution[-1].norm() > 1.9  # it went up to the boundary


def test_box_projection_keeps_theta_in_its_box():
    lower, upper = torch.tensor([0.1, 0.5]), torch.tensor([2.0, 1.0])
    push = torch.tensor([[-5.0, 5.0]])
    solution = odeint(lambda t, th: project_box(th, push.expand_as(th), lower, upper), torch.tensor([[1.0, 0.7]]),
                      torch.linspace(0, 5, 100), rtol=1e-9, atol=1e-12)
    assert (solution >= lower - 1e-9).all() and (solution <= upper + 1e-9).all()
    torch.testing.assert_close(solution[-1, 0], torch.tensor([0.1, 1.0]), rtol=0, atol=1e-3)
    # well inside the box the rate is untouched, and an inward rate at a face passes
    middle = torch.tensor([[1.0, 0.75]])
    torch.testing.assert_close(project_box(middle, push, lower, upper), push)
    inward = project_box(torch.tensor([[0.1, 1.0]]), torch.tensor([[1.0, -1.0]]), lower, upper)
    torch.testing.assert_close(inward, torch.tensor([[1.0, -1.0]]))


def test_ball_projection_in_a_batch_acts_on_the_runs_in_the_shell_only():
    """One run in the shell radius / sqrt(1.1) < ||W|| <= radius, with an outward rate: only its rate changes, by
    the formula; with every run inside, the rate comes back as it is (the early return)."""
    weights = torch.tensor([[0.1, 0.2, 0.0], [0.0, 0.99, 0.0], [0.5, 0.0, 0.0]])
    rate = torch.tensor([[1.0, 1.0, 1.0], [0.3, 2.0, -1.0], [1.0, 0.0, 0.0]])
    projected = project_ball(weights, rate, radius=1.0)
    torch.testing.assert_close(projected[[0, 2]], rate[[0, 2]], rtol=0, atol=0)
    w, r = weights[1], rate[1]
    f = (1.1 * (w @ w) - 1.0) / 0.1
    torch.testing.assert_close(projected[1], r - w * (w @ r) / (w @ w) * f, rtol=1e-15, atol=0)
    torch.testing.assert_close(project_ball(weights[[0, 2]], rate[[0, 2]], radius=1.0), rate[[0, 2]], rtol=0, atol=0)


@pytest.mark.parametrize("rows", [1, 5])
def test_the_early_return_gives_what_the_formula_gives(monkeypatch, rows):
    """The test on ||W||^2 that returns the rate unchanged (one radius for every run, or one per run as a sweep
    batched into one run has them) against the formula evaluated for every run: the same numbers, exactly."""
    torch.manual_seed(1)
    weights = torch.randn(rows, 4, dtype=torch.float64)
    rate = torch.randn(rows, 4, dtype=torch.float64) + 3.0 * weights  # outward: what the shell scales down
    norms = weights.norm(dim=-1, keepdim=True)
    in_the_shell = float(norms.max()) * 1.02  # the largest in the shell radius / sqrt(1.1) < ||W|| <= radius
    per_run = norms * torch.linspace(1.02, 5.0, rows, dtype=torch.float64)[:, None]  # the first run in its shell
    radii = [in_the_shell, 10.0 * float(norms.max()), per_run, 10.0 * per_run]
    early = [project_ball(weights, rate, radius) for radius in radii]
    monkeypatch.setattr(projection, "eager", lambda: False)  # as traced: the formula for every run
    for radius, got in zip(radii, early):
        torch.testing.assert_close(got, project_ball(weights, rate, radius), rtol=0, atol=0)
    assert not torch.equal(early[0], rate) and torch.equal(early[1], rate)  # the shell changes the rate


def test_no_rows_project_to_no_rows():
    empty = torch.zeros(0, 3)
    assert project_ball(empty, empty, radius=1.0).shape == (0, 3)


@pytest.mark.parametrize("law", ["critic", "actor"])
def test_initial_weights_outside_the_ball_are_warned_of_inside_ones_are_not(law, caplog):
    """The projection keeps weights in that start in; weights that start outside it pulls in (a run other than the
    one configured), so the build says so, with the norm and the bound."""
    from aac_torch.bases import PolynomialBasis
    from aac_torch.learning import Actor, Cost, Critic

    basis = PolynomialBasis(n_inputs=3)  # 6 features: initial weights 1.0 have norm sqrt(6) = 2.449
    make = {"critic": lambda **kw: Critic(basis, **kw),
            "actor": lambda **kw: Actor(basis, R=Cost(n=3, m=2).R, **kw)}[law]
    with caplog.at_level("WARNING", logger="aac_torch"):
        make(initial_weights=1.0, weight_bound=2.5)
        assert not caplog.records
        make(initial_weights=1.0, weight_bound=1.5)
    [record] = caplog.records
    assert record.getMessage() == (f"{law.capitalize()}: initial_weights of norm 2.449 lie outside weight_bound = 1.5; "
                                   "the projection pulls them in over the first steps")
