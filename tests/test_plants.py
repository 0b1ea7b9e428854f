import math

import pytest
import torch

from aac_torch.plants import DriftFreePlant, WheeledMobileRobot


def kron_row(u: torch.Tensor, n: int) -> torch.Tensor:
    """(u^T kron I_n) for one u, built with torch.kron independently of the plant code."""
    return torch.kron(u[None, :], torch.eye(n))


def test_wmr_gain_is_the_paper_matrix():
    plant = WheeledMobileRobot(a=1.5, b=0.7)
    x = torch.tensor([[0.3, -1.0, 0.4], [2.0, 1.0, -2.5]])
    g = plant.gain(x, plant.theta_true)
    for k in range(2):
        psi = x[k, 2]
        expected = torch.tensor([[1.5 * math.cos(psi), 0.0], [1.5 * math.sin(psi), 0.0], [0.0, 0.7]])
        torch.testing.assert_close(g[k], expected, rtol=0, atol=1e-15)


def test_kronecker_identity_on_random_inputs():
    torch.manual_seed(0)
    plant = WheeledMobileRobot()
    x, u, theta = torch.randn(16, 3), torch.randn(16, 2), torch.rand(16, 2) + 0.5
    g = plant.gain(x, theta)
    gu = torch.einsum("bnm,bm->bn", g, u)
    # column-major vec: vec(g)[j*n + i] = g[i, j]
    vec_g = g.transpose(1, 2).reshape(16, -1)
    torch.testing.assert_close(plant.vec_gain(x, theta), vec_g, rtol=0, atol=1e-15)
    calY, drift = plant.lip_regressor(x, u)
    for k in range(16):
        row = kron_row(u[k], 3)
        torch.testing.assert_close(row @ vec_g[k], gu[k], rtol=0, atol=1e-13)
        torch.testing.assert_close(row @ plant.regressor(x)[k] @ theta[k], gu[k], rtol=0, atol=1e-13)
        torch.testing.assert_close(calY[k], row @ plant.regressor(x)[k], rtol=0, atol=1e-15)
    torch.testing.assert_close(torch.einsum("bnp,bp->bn", calY, theta) + drift, gu, rtol=0, atol=1e-13)


def test_true_derivative_defaults_to_the_true_gain():
    plant = WheeledMobileRobot(a=2.0, b=0.5)
    x, u = torch.tensor([[0.0, 0.0, math.pi / 2]]), torch.tensor([[1.0, 2.0]])
    torch.testing.assert_close(plant.true_derivative(torch.tensor(0.0), x, u), torch.tensor([[0.0, 2.0, 1.0]]),
                               rtol=0, atol=1e-15)


class _Offset(DriftFreePlant):
    """g(x, theta) = [theta x_1, 1]^T plus, with ``moving``, x_2 on the first row: a plant with a theta-free part."""

    def __init__(self, moving: bool = False):
        super().__init__(n=2, m=1, p=1)
        self.moving = moving
        self.set_theta_true([3.0])

    def regressor(self, x):
        return torch.stack([x[:, 0], x.new_zeros(x.shape[0])], dim=1)[:, :, None]

    def regressor_offset(self, x):
        first = x[:, 1] if self.moving else x.new_zeros(x.shape[0])
        return torch.stack([first, x.new_ones(x.shape[0])], dim=1)


def test_theta_free_part_enters_vec_gain():
    plant = _Offset()
    x, u = torch.tensor([[2.0, 5.0]]), torch.tensor([[0.5]])
    torch.testing.assert_close(plant.gain(x, plant.theta_true), torch.tensor([[[6.0], [1.0]]]))
    calY, drift = plant.lip_regressor(x, u)
    torch.testing.assert_close(calY @ plant.theta_true + drift, torch.tensor([[3.0, 0.5]]))


def test_theta_true_must_match_p():
    plant = WheeledMobileRobot()
    with pytest.raises(ValueError, match=r"\(2,\) or \(B, 2\)"):
        plant.set_theta_true([1.0, 2.0, 3.0])


def test_closed_loop_shares_y0_only_with_a_true_derivative_that_takes_it():
    """The closed loop computes y0(x) once for g(x, theta_hat) and the true g where the plant's true_derivative takes
    ``offset``; a user's override of the older signature (no ``offset``) is called as before, with the same rates."""
    from aac_torch.bases import PolynomialBasis
    from aac_torch.closed_loop import ClosedLoop
    from aac_torch.learning import Actor, ConcurrentLearningEstimator, Cost, Critic
    from aac_torch.probing import PaperProbe

    class OldSignature(_Offset):
        def true_derivative(self, t, x, u, hidden=None, regressor=None):
            return super().true_derivative(t, x, u, hidden, regressor)

    def rates(plant):
        basis = PolynomialBasis(plant.n, degrees=[2])
        cost = Cost(plant.n, plant.m, Q=1.0, R=1.0)
        system = ClosedLoop(plant, basis, cost, Critic(basis, initial_weights=0.5),
                            Actor(basis, cost.R, initial_weights=0.4), ConcurrentLearningEstimator(plant.p),
                            PaperProbe(), torch.zeros(plant.n))
        state = system.initial_state(torch.tensor([[0.3, -0.2], [1.0, 0.5]]))
        return system._shares_offset, system.rates(torch.tensor(0.2), state, system.new_stack(2))

    shares, new = rates(_Offset(moving=True))
    shares_old, old = rates(OldSignature(moving=True))
    assert shares and not shares_old
    for a, b in zip(new, old):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
