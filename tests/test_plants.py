import math

import pytest
import torch

from aac_torch.errors import ConfigError
from aac_torch.plants import DriftFreePlant, WheeledMobileRobot
from aac_torch.simulation import simulate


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


# --- the contract a plant is checked against before a run --------------------------------------------------------
class _Scalar(DriftFreePlant):
    """x' = a u (n = m = p = 1), for the contract's checks below."""

    def __init__(self, a=2.0, dtype=torch.float64):
        super().__init__(n=1, m=1, p=1)
        self.set_theta_true(torch.tensor([a], dtype=dtype))

    def regressor(self, x):
        return x.new_ones(x.shape[0], 1, 1)


def _loop(plant):
    from aac_torch.bases import PolynomialBasis
    from aac_torch.closed_loop import ClosedLoop
    from aac_torch.learning import Actor, ConcurrentLearningEstimator, Cost, Critic
    from aac_torch.probing import SinesProbe

    with _float64():
        basis = PolynomialBasis(n_inputs=plant.n)
        cost = Cost(plant.n, plant.m, Q=1.0, R=1.0)
        return ClosedLoop(plant, basis, cost, Critic(basis, initial_weights=1.0),
                          Actor(basis, R=cost.R, initial_weights=1.0), ConcurrentLearningEstimator(n_params=plant.p),
                          SinesProbe(), torch.zeros(plant.n, dtype=torch.float64))


def _float64():
    from aac_torch.torch_settings import default_dtype
    return default_dtype(torch.float64)


def _refused(check) -> ConfigError:
    with pytest.raises(ConfigError) as error:
        check()
    assert "\n" not in str(error.value)
    return error.value


X0 = torch.tensor([[1.0], [1.0]], dtype=torch.float64)


def test_per_run_parameters_of_another_batch_size_are_checked_on_rows_of_those_runs():
    class WrongY(_Scalar):
        def regressor(self, x):
            return x.new_ones(x.shape[0], 1)

    plant = WrongY()
    plant.set_theta_true(torch.tensor([[2.0], [1.5], [1.0]], dtype=torch.float64))
    error = _refused(lambda: plant.check_contract(X0))
    assert error.key == "regressor" and error.got == (2, 1), str(error)
    error = _refused(lambda: simulate(_loop(plant), torch.ones(3, 1, dtype=torch.float64), 0.1, 0.01))
    assert error.key == "plant.regressor", str(error)
    good = _Scalar()
    good.set_theta_true(torch.tensor([[2.0], [1.5], [1.0]], dtype=torch.float64))
    good.check_contract(X0)
    assert good.theta_true.shape == (3, 1)  # the rows' parameters only inside the check


@pytest.mark.parametrize("method, key", [("regressor", "regressor"), ("regressor_offset", "regressor_offset"),
                                         ("initial_hidden", "initial_hidden"), ("true_derivative", "true_derivative")])
def test_a_method_in_another_dtype_is_named_with_the_dtype(method, key):
    class Float32(_Scalar):
        hidden_dim = 1

    original = getattr(_Scalar, method)
    setattr(Float32, method, lambda self, *args, **kwargs: original(self, *args, **kwargs).float())
    error = _refused(lambda: Float32().check_contract(X0))
    assert error.key == key and "in float64 (the run's dtype)" in str(error), str(error)
    assert error.got == "float32", str(error)


def test_true_parameters_in_another_dtype_are_named_not_x0():
    error = _refused(lambda: _Scalar(dtype=torch.float32).check_contract(X0))
    assert error.key == "theta_true" and "in float64" in str(error), str(error)
    system = _loop(_Scalar(dtype=torch.float32))
    error = _refused(lambda: system.check_initial_states(X0[:1]))
    assert error.key == "plant.theta_true" and "in float64" in str(error), str(error)


def test_a_true_derivative_without_the_loop_s_arguments_is_refused_before_the_run():
    class Truer(_Scalar):
        def true_derivative(self, t, x, u, hidden=None):
            return self.theta_rows(x.shape[0]) * u * (1.0 + 0.1 * x ** 2)

    error = _refused(lambda: Truer().check_contract(X0))
    assert error.key == "true_derivative" and "regressor" in error.expected, str(error)
    error = _refused(lambda: simulate(_loop(Truer()), X0[:1], 0.1, 0.01))
    assert error.key == "plant.true_derivative", str(error)


def test_the_hidden_state_s_rate_is_checked():
    class Hidden(_Scalar):
        hidden_dim = 1

        def initial_hidden(self, x0):
            return x0.new_full((x0.shape[0], 1), 2.0)

        def hidden_derivative(self, t, x, u, hidden):
            return (-0.1 * hidden).squeeze(1)

    error = _refused(lambda: Hidden().check_contract(X0))
    assert error.key == "hidden_derivative" and error.got == (2,) and "(2, 1)" in str(error), str(error)


def test_a_failure_near_the_goal_says_where():
    class NaNLow(_Scalar):
        def regressor(self, x):
            y = x.new_ones(x.shape[0], 1, 1)
            return torch.where(x[:, :1, None] < 0.5, torch.full_like(y, float("nan")), y)

    NaNLow().check_contract(X0)
    error = _refused(lambda: _loop(NaNLow()).check_initial_states(X0[:1]))
    assert error.key == "plant.regressor" and "at x0" not in str(error) and "goal" in str(error), str(error)


def test_sizes_may_be_any_integral_type_but_not_bools():
    import numpy as np

    plant = _Scalar()
    plant.n = np.int64(1)
    plant.check_sizes()
    plant.n = True
    assert _refused(plant.check_sizes).key == "n"


class _GradientRegressor(DriftFreePlant):
    """Y(x) = d/dx (x^2 / 2 + 2 x) by autograd: what simulate's inference mode refuses, with the way out said."""

    def __init__(self):
        super().__init__(n=1, m=1, p=1)
        self.set_theta_true([1.0])

    def regressor(self, x):
        with torch.enable_grad():
            z = x.detach().requires_grad_(True)
            (slope,) = torch.autograd.grad((0.5 * z ** 2 + 2 * z).sum(), z)
        return slope[:, :, None]


def test_a_regressor_that_differentiates_is_refused_under_inference_mode_with_the_way_out():
    states = torch.tensor([[1.0], [2.0]], dtype=torch.float64)
    _GradientRegressor().to(torch.float64).check_contract(states)  # as the build checks it
    with torch.inference_mode(), pytest.raises(ConfigError) as error:
        _GradientRegressor().to(torch.float64).check_contract(states)
    assert error.value.key == "regressor" and "torch.inference_mode(False)" in str(error.value)


def test_a_regressor_that_turns_nan_mid_run_is_named_as_the_right_hand_side_not_an_overflow():
    """The stall said "its error overflowed" for a NaN in a user's Y(x)."""
    class NaNBand(_Scalar):
        def regressor(self, x):
            y = x.new_ones(x.shape[0], 1, 1)
            return torch.where(((x > 0.4) & (x < 0.6))[:, :, None], torch.full_like(y, float("nan")), y)

    result = simulate(_loop(NaNBand()), torch.ones(1, 1, dtype=torch.float64), 3.0, 0.01)
    assert result.status == "diverged" and "the right-hand side or its error estimate not finite" in result.message
