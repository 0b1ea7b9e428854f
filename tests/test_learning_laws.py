"""The critic and actor laws on hand-computed cases (numbers worked out on paper in the comments)."""

import math

import pytest
import torch

from aac_torch.bases import PolynomialBasis
from aac_torch.errors import ConfigError
from aac_torch.learning import Actor, Critic, QuadraticCost


def test_critic_law_hand_computed():
    basis = PolynomialBasis(1, terms=["x1^2", "x1^3"])  # N = 2
    critic = Critic(basis, gamma_c=3.0, c1=0.5, c2=1.0, initial_weights=[1.0, 1.0])
    w = torch.tensor([[1.0, 2.0]])
    gamma = torch.tensor([[[2.0, 0.0], [0.0, 1.0]]])
    delta = torch.tensor([0.5])
    # Gamma w = (2, 2); w^T Gamma w = 6; 1 + c1 * 6 = 4
    # Wc_dot = -3 (2, 2) 0.5 / 4 = (-0.75, -0.75);  Gamma_dot = -3 (2,2)(2,2)^T / 4 = -3 [[1, 1], [1, 1]]
    wc_rate, gamma_rate = critic.rates(torch.tensor([[1.0, 1.0]]), gamma, w, delta)
    torch.testing.assert_close(wc_rate, torch.tensor([[-0.75, -0.75]]), rtol=0, atol=1e-15)
    torch.testing.assert_close(gamma_rate, torch.full((1, 2, 2), -3.0), rtol=0, atol=1e-15)
    # delta = Wc^T w + r = 1 + 2 + 4
    torch.testing.assert_close(critic.bellman_error(torch.tensor([[1.0, 1.0]]), w, torch.tensor([4.0])),
                               torch.tensor([7.0]))


def test_gamma_rate_can_be_set_apart_from_gamma_c():
    basis = PolynomialBasis(1, terms=["x1^2", "x1^3"])
    critic = Critic(basis, gamma_c=3.0, c1=0.5, c2=1.0, gamma=1.5)
    _, gamma_rate = critic.rates(torch.zeros(1, 2), torch.tensor([[[2.0, 0.0], [0.0, 1.0]]]),
                                 torch.tensor([[1.0, 2.0]]), torch.tensor([0.5]))
    torch.testing.assert_close(gamma_rate, torch.full((1, 2, 2), -1.5), rtol=0, atol=1e-15)


def test_critic_initial_state_is_c2_identity():
    critic = Critic(PolynomialBasis(3, degrees=[2]), gamma_c=1.0, c1=1.0, c2=100.0, initial_weights=5.0)
    weights, gamma = critic.initial_state(4)
    assert weights.shape == (4, 6) and torch.all(weights == 5.0)
    torch.testing.assert_close(gamma, 100.0 * torch.eye(6).expand(4, 6, 6))


def test_actor_control_and_law_hand_computed():
    basis = PolynomialBasis(1, terms=["x1^2", "x1^3"])  # N = 2, with m = 1
    actor = Actor(basis, R=torch.tensor([[2.0]]), gamma_a=0.1, gamma_a2=2.0)
    phi_gain = torch.tensor([[[1.0], [2.0]]])  # phi' g: (B, N, m)
    wa, wc = torch.tensor([[3.0, 1.0]]), torch.tensor([[1.0, 1.0]])
    # u_hat = -1/2 R^-1 (phi' g)^T Wa = -1/2 * 1/2 * (3 + 2) = -1.25
    torch.testing.assert_close(actor.control(wa, phi_gain), torch.tensor([[-1.25]]))
    # g_phi = [[1, 2], [2, 4]] / 2; g_phi (Wa - Wc) = g_phi (2, 0) = (1, 2); sqrt(1 + w^T w) = sqrt(6)
    # Wa_dot = -0.1 (1, 2) 0.5 / sqrt(6) - 2 (2, 0)
    w, delta = torch.tensor([[1.0, 2.0]]), torch.tensor([0.5])
    expected = torch.tensor([[-0.05 / math.sqrt(6) - 4.0, -0.1 / math.sqrt(6)]])
    torch.testing.assert_close(actor.rate(wa, wc, phi_gain, w, delta), expected, rtol=0, atol=1e-15)


def test_initial_weights_of_the_wrong_size_name_the_argument():
    basis = PolynomialBasis(3, degrees=[2])
    with pytest.raises(ConfigError, match=r"^initial_weights: expected .*6"):
        Critic(basis, gamma_c=1.0, c1=1.0, c2=1.0, initial_weights=[1.0, 2.0])
    with pytest.raises(ConfigError, match="^initial_weights: expected"):
        Actor(basis, torch.eye(2), gamma_a=1.0, gamma_a2=1.0, initial_weights=[1.0] * 7)


def test_quadratic_cost_and_matrix_forms():
    cost = QuadraticCost(2, 2, Q=[1.0, 3.0], R=[[2.0, 0.5], [0.5, 1.0]])
    xbar, u = torch.tensor([[1.0, 2.0]]), torch.tensor([[1.0, -1.0]])
    # Q: 1 + 3 * 4 = 13;  u^T R u = 2 - 0.5 - 0.5 + 1 = 2
    torch.testing.assert_close(cost(xbar, u), torch.tensor([15.0]))
    torch.testing.assert_close(QuadraticCost(3, 2, Q=2.0).Q, 2.0 * torch.eye(3))


@pytest.mark.parametrize("R, expected", [([[1.0, 2.0], [0.0, 1.0]], "symmetric"), ([[1.0, 2.0], [2.0, 1.0]], "positive definite"),
                                         (-1.0, "positive definite"), ([1.0, 2.0, 3.0], "2x2")])
def test_bad_R_names_the_key(R, expected):
    with pytest.raises(ConfigError, match=f"^R: expected .*{expected}"):
        QuadraticCost(2, 2, Q=1.0, R=R)


def test_indefinite_Q_names_the_key():
    with pytest.raises(ConfigError, match="^Q: expected"):
        QuadraticCost(2, 2, Q=[1.0, -1.0], R=1.0)
