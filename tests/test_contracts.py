"""Every user _target_ checked against its contract when the experiment is built (a one-line ConfigError on the key,
not a traceback in the first step), messages that keep their cause, and runs refused before they exhaust memory."""

import os
import textwrap
import time

import pytest

import aac_torch as aac
from aac_torch import memory
from aac_torch.bases import RBFBasis
from aac_torch.objective import Objective, metric_names

# A user's module, importable as a user's own would be (on sys.path, outside the package). Its plants mirror the
# WMR's sizes (n = 3, m = 2, p = 2), so experiment=wmr_paper's cost, basis and estimator fit them.
USER_MODULE = '''
import torch
from aac_torch import DriftFreePlant
from aac_torch.bases import Basis
from aac_torch.probing import Probe
from aac_torch.closed_loop import Policy


class Good(DriftFreePlant):
    def __init__(self, **options):
        super().__init__(n=3, m=2, p=2)
        self.set_theta_true([1.5, 1.0])

    def regressor(self, x):
        y = x.new_zeros(x.shape[0], 6, 2)
        y[:, 0, 0] = y[:, 1, 0] = y[:, 5, 1] = 1.0
        return y


class WrongY(Good):
    def regressor(self, x):
        return x.new_zeros(x.shape[0], 6, 3)


class UnbatchedY(Good):
    def regressor(self, x):
        return x.new_zeros(6, 2)


class FixedBatchY(Good):
    def regressor(self, x):
        return x.new_zeros(1, 6, 2)


class NanY(Good):
    def regressor(self, x):
        return x.new_full((x.shape[0], 6, 2), float("nan"))


class RaisingY(Good):
    def regressor(self, x):
        return x[:, 7]


class WrongOffset(Good):
    def regressor_offset(self, x):
        return x.new_zeros(x.shape[0], 5)


class WrongDerivative(Good):
    def true_derivative(self, t, x, u, hidden=None, regressor=None):
        return x.new_zeros(x.shape[0], 2)


class NoTheta(DriftFreePlant):
    def __init__(self, **options):
        super().__init__(n=3, m=2, p=2)

    def regressor(self, x):
        return x.new_zeros(x.shape[0], 6, 2)


class WrongTheta(NoTheta):
    def __init__(self, **options):
        super().__init__()
        self.register_buffer("theta_true", torch.ones(3))


class Sized(Good):
    def __init__(self, n=3, **options):
        super().__init__()
        self.n = n


class Boom(Good):
    def __init__(self, **options):
        raise RuntimeError("boom\\nsecond line")


class Strict(Good):
    def __init__(self, a=1.5, b=1.0):
        super().__init__()


class NotAPlant(torch.nn.Module):
    def __init__(self, **options):
        super().__init__()


class Features(Basis):
    def __init__(self, n_inputs, extra=0, jacobian_extra=0, **options):
        super().__init__()
        self.n_inputs, self.n_features = n_inputs, 6
        self.extra, self.jacobian_extra = extra, jacobian_extra

    def forward(self, xbar):
        return xbar.new_zeros(xbar.shape[0], self.n_features + self.extra)

    def jacobian(self, xbar):
        return xbar.new_zeros(xbar.shape[0], self.n_features, self.n_inputs + self.jacobian_extra)


class TwoJacobians(Features):
    """A phi' from features_and_jacobian that is not the one jacobian gives."""

    def features_and_jacobian(self, xbar):
        return self(xbar), self.jacobian(xbar) + 1.0


class Squares(Basis):
    """phi = (x1^2, x2^2, x3^2, x1 x2, x1 x3, x2 x3) with its Jacobian written by hand; sign=-1 slips in one row."""

    def __init__(self, n_inputs, sign=1.0, **options):
        super().__init__()
        self.n_inputs, self.n_features, self.sign = n_inputs, 6, sign

    def forward(self, xbar):
        x1, x2, x3 = xbar.unbind(1)
        return torch.stack([x1 * x1, x2 * x2, x3 * x3, x1 * x2, x1 * x3, x2 * x3], dim=1)

    def jacobian(self, xbar):
        x1, x2, x3 = xbar.unbind(1)
        z = torch.zeros_like(x1)
        rows = [[2 * x1, z, z], [z, 2 * x2, z], [z, z, 2 * x3], [self.sign * x2, x1, z], [x3, z, x1], [z, x3, x2]]
        return torch.stack([torch.stack(row, dim=1) for row in rows], dim=1)


class WideProbe(Probe):
    def __init__(self, **options):
        super().__init__()

    def forward(self, t, batch_size, m):
        return t.new_zeros(batch_size, m + 1)


class NanPolicy(Policy):
    def forward(self, t, x, xbar, hidden, plant):
        return x.new_full((x.shape[0], plant.m), float("nan"))


class WidePolicy(Policy):
    def forward(self, t, x, xbar, hidden, plant):
        return x.new_zeros(x.shape[0], plant.m + 1)


def vector_cost(xbar):
    return xbar ** 2
'''


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    (tmp_path / "usercontract.py").write_text(textwrap.dedent(USER_MODULE))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path


def refused(*overrides: str) -> aac.ConfigError:
    with pytest.raises(aac.ConfigError) as error:
        aac.build(aac.compose(*overrides))
    return error.value


CONTRACTS = [
    (["plant._target_=usercontract.WrongY"], "plant._target_", "(2, 6, 2)"),
    (["plant._target_=usercontract.UnbatchedY"], "plant._target_", "Y(x) of shape (B, n*m, p)"),
    (["plant._target_=usercontract.FixedBatchY"], "plant._target_", "regressor"),
    (["plant._target_=usercontract.NanY"], "plant._target_", "finite"),
    (["plant._target_=usercontract.RaisingY"], "plant._target_", "IndexError"),
    (["plant._target_=usercontract.WrongOffset"], "plant._target_", "y0(x)"),
    (["plant._target_=usercontract.WrongDerivative"], "plant._target_", "true_derivative"),
    (["plant._target_=usercontract.NoTheta"], "plant._target_", "set_theta_true"),
    (["plant._target_=usercontract.WrongTheta"], "plant._target_", "theta_true"),
    (["plant._target_=usercontract.NotAPlant"], "plant._target_", "DriftFreePlant"),
    (["plant._target_=usercontract.Sized", "+plant.n=0"], "plant.n", "positive integer"),
    (["plant._target_=usercontract.Boom"], "plant", "RuntimeError: boom"),
    (["plant._target_=usercontract.Strict", "+plant.c=1"], "plant", "unexpected keyword argument 'c'"),
    (["basis._target_=usercontract.Features", "+basis.extra=1"], "basis._target_", "phi(xbar) of shape (B, N)"),
    (["basis._target_=usercontract.Features", "+basis.jacobian_extra=1"], "basis._target_", "(B, N, n)"),
    (["basis._target_=usercontract.Good"], "basis._target_", "Basis"),
    (["basis._target_=usercontract.TwoJacobians"], "basis._target_", "second part of features_and_jacobian"),
    (["basis._target_=usercontract.Squares", "+basis.sign=-1"], "basis._target_", "derivative of forward(xbar)"),
    (["basis._target_=aac_torch.bases.Nope"], "basis._target_", "importable"),
    (["basis._target_=collections.OrderedDict"], "basis._target_", "Basis"),
    (["cost.Q={_target_:usercontract.vector_cost}"], "cost.Q", "(B,)"),
    (["probing._target_=usercontract.WideProbe"], "probing", "(2, 2)"),
    (["+controller.policy={_target_:usercontract.NanPolicy}"], "controller.policy", "finite"),
    (["+controller.policy={_target_:usercontract.WidePolicy}"], "controller.policy", "(B, m)"),
    (["controller=classic_ibvs"], "controller.policy", "image-based visual servo"),
    (["seed=100000000000000000000000"], "seed", "64 bits"),
    (["batch.seed=100000000000000000000000"], "batch.seed", "64 bits"),
    (["basis=rbf", "basis.seed=-100000000000000000000000"], "basis.seed", "64 bits"),
    (["dt_sample=1e-12"], "dt_sample", "sampling interval of at least"),
    (["t_final=1e8", "dt_sample=10"], "estimator.dt_stack", "at least"),
    (["objective.metric=nonexistent"], "objective.metric", "final_state_error"),
]


@pytest.mark.parametrize("overrides, key, expected", CONTRACTS, ids=[" ".join(case[0]) for case in CONTRACTS])
def test_a_broken_contract_is_a_config_error_on_its_key(user_module, overrides, key, expected):
    error = refused(*overrides)
    assert error.key == key, str(error)
    assert expected in str(error) and "\n" not in str(error), str(error)


def test_a_user_basis_whose_jacobian_is_its_derivative_builds(user_module):
    assert aac.build(aac.compose("basis._target_=usercontract.Squares")).system.basis.n_features == 6


def test_a_good_user_plant_builds(user_module):
    experiment = aac.build(aac.compose("plant._target_=usercontract.Good"))
    assert type(experiment.system.plant).__name__ == "Good"


def test_the_metrics_a_plant_or_a_camera_adds_are_accepted():
    experiment = aac.build(aac.compose("experiment=ibvs_paper", "objective.metric=true_inverse_depth"))
    assert experiment.camera is not None
    aac.build(aac.compose("experiment=ibvs_paper", "objective.metric=final_pixel_error"))
    assert "final_pixel_error" not in metric_names() and "final_pixel_error" in metric_names(camera=True)
    with pytest.raises(aac.ConfigError) as error:
        Objective(metric="final_pixel_error").check_metric(metric_names())
    assert error.value.key == "metric"


# --- memory: refused at once, before anything of that size exists ------------------------------------------------

@pytest.mark.parametrize("overrides, key", [
    (["batch.size=1000000000"], "batch.size"),
    (["batch=monte_carlo", "batch.size=1000000000000"], "batch.size"),
    (["basis=rbf", "basis.layout=grid", "basis.counts=[1000,1000,1000]"], "basis.counts"),
    (["basis=rbf", "basis.n_centres=1000000000"], "basis.n_centres"),
    (["estimator.stack_size=2147483647"], "estimator.stack_size"),  # it was blamed on the basis
])
def test_a_run_that_cannot_fit_is_refused_before_it_allocates(overrides, key):
    if memory.available_bytes() is None:
        pytest.skip("this machine does not say how much memory it has")
    start = time.perf_counter()
    error = refused(*overrides)
    assert time.perf_counter() - start < 10
    assert error.key == key and "fits in memory" in str(error) and "GiB available" in str(error), str(error)


def test_require_names_the_key_and_the_sizes(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda device=None: 20 * memory.GIB)
    memory.require(10 * memory.GIB, "batch.size", 8)
    with pytest.raises(aac.ConfigError) as error:
        memory.require(1200 * memory.GIB, "batch.size", 1000000000)
    assert str(error.value) == ("batch.size: expected a run that fits in memory (about 1.2e+03 GiB needed, 20 GiB "
                                "available), got 1000000000")
    monkeypatch.setattr(memory, "available_bytes", lambda device=None: None)
    memory.require(1e30, "batch.size", 1)  # unknown: nothing refused


def test_available_memory_is_read():
    available = memory.available_bytes()
    assert available is None or available > 0


def test_the_rbf_basis_refuses_its_own_argument():
    with pytest.raises(aac.ConfigError) as error:
        RBFBasis(3, layout="grid", counts=[10 ** 4] * 3)
    assert error.value.key == "counts"
    with pytest.raises(aac.ConfigError) as error:
        RBFBasis(3, seed=2 ** 64)
    assert error.value.key == "seed"


# --- through the real CLI ------------------------------------------------------------------------------------------

@pytest.fixture
def user_cli(aac_run, user_module, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(user_module), os.environ.get("PYTHONPATH")])))
    return aac_run


@pytest.mark.parametrize("overrides, key, expected", [
    (["plant._target_=usercontract.WrongY"], "plant._target_", "Y(x) of shape (B, n*m, p)"),
    (["plant._target_=usercontract.Boom"], "plant", "RuntimeError: boom"),
    (["batch.size=1000000000"], "batch.size", "fits in memory"),
    (["controller=classic_ibvs"], "controller.policy", "image-based visual servo"),
    (["basis._target_=aac_torch.bases.Nope"], "basis._target_", "importable"),
])
def test_through_the_cli_one_line_and_exit_2(user_cli, overrides, key, expected):
    line = user_cli(*overrides, timeout=120).config_error_line()
    assert line.startswith(f"aac-run: config error: {key}: expected") and expected in line, line


def test_a_function_node_whose_target_does_not_import_is_one_line_and_nothing_logged(caplog):
    """hydra.utils.get_object logged three lines at ERROR (on the terminal, under aac-run) before the builder's
    one-line error."""
    error = refused("cost.Q={_target_:bogus.x}")
    assert error.key == "cost.Q._target_" and "\n" not in str(error)
    assert [record.getMessage() for record in caplog.records if record.name.startswith("hydra")] == []
