"""Errors name arguments: a module built from Python reports its own argument names, the builder adds the config key.
And each configurable class documents every constructor argument (numpydoc), whose defaults live in its signature."""

import inspect
import math

import pytest
import torch

import aac_torch as aac
from aac_torch.baselines import ClassicIBVS
from aac_torch.bases import MLPBasis, PolynomialBasis, RBFBasis
from aac_torch.divergence import Limits
from aac_torch.errors import ConfigError, check_gains
from aac_torch.learning import Actor, ConcurrentLearningEstimator, Cost, Critic
from aac_torch.monte_carlo import BatchSpec, SuccessCriterion
from aac_torch.outputs.settings import OutputSettings
from aac_torch.plants import ImageBasedVisualServo, LinearDriftFree, PinholeCamera, WheeledMobileRobot
from aac_torch.probing import NoProbe, PaperProbe, SinesProbe
from aac_torch.simulation import SolverSettings


def test_within_puts_the_key_inside_a_config_node():
    error = ConfigError("B0", "x", [[1]])
    within = error.within("plant")
    assert isinstance(within, ConfigError) and isinstance(within, ValueError)
    assert (within.key, within.expected, within.got) == ("plant.B0", "x", [[1]])
    assert str(within) == "plant.B0: expected x, got [[1]]"
    assert error.key == "B0"  # a new error; the module's own is unchanged
    assert ConfigError("B0", "x").within("plant").key == "plant.B0"
    nested = ConfigError("step_size", "x").within("options").within("solver")
    assert str(nested) == "solver.options.step_size: expected x"


def test_check_gains_names_the_arguments():
    with pytest.raises(ConfigError, match="^gamma_c: expected a positive, finite number"):
        check_gains(positive={"gamma_c": 0.0})
    with pytest.raises(ConfigError, match="^c1: expected a non-negative, finite number"):
        check_gains(positive={"gamma_c": 1.0}, non_negative={"c1": -1.0})


BASIS = PolynomialBasis(2, degrees=[2])


@pytest.mark.parametrize("make, key", [
    (lambda: LinearDriftFree(B0=[[float("nan")]]), "B0"),
    (lambda: LinearDriftFree(theta=-1.0), "theta"),
    (lambda: ImageBasedVisualServo(inverse_depth=[0.5, 0.6]), "inverse_depth"),
    (lambda: PinholeCamera(focal_length=0.0), "focal_length"),
    (lambda: PolynomialBasis(2, terms=["x3^2"]), "terms"),
    (lambda: RBFBasis(2, high=-2.0), "high"),
    (lambda: MLPBasis(2, activation="relu"), "activation"),
    (lambda: Critic(BASIS, gamma_c=-1.0), "gamma_c"),
    (lambda: Critic(BASIS, initial_weights=[1.0, 2.0]), "initial_weights"),
    (lambda: Critic(PolynomialBasis(2, terms=["x1"])), "basis"),
    (lambda: Actor(BASIS, torch.eye(2), gamma_a2=0.0), "gamma_a2"),
    (lambda: ConcurrentLearningEstimator(1, theta_min=-1.0), "theta_min"),
    (lambda: ConcurrentLearningEstimator(1, theta_hat0=50.0), "theta_hat0"),
    (lambda: Cost(2, 2, Q=[1.0, -1.0]), "Q"),
    (lambda: Cost(2, 2, R=-1.0), "R"),
    (lambda: SinesProbe(decay=-1.0), "decay"),
    (lambda: ClassicIBVS(gain=0.0), "gain"),
    (lambda: Limits(error_ratio=0.0), "error_ratio"),
    (lambda: SolverSettings(method="leapfrog"), "method"),
    (lambda: SolverSettings(rtol=0.0), "rtol"),
    (lambda: SolverSettings(method="rk4"), "options.step_size"),
    (lambda: SolverSettings(compile="yes"), "compile"),
    (lambda: BatchSpec(size=0), "size"),
    (lambda: BatchSpec(success={"metric": "luck"}), "success.metric"),
    (lambda: SuccessCriterion(tolerance=0.0), "tolerance"),
])
def test_a_module_built_from_python_names_its_own_argument(make, key):
    with pytest.raises(ConfigError) as error:
        make()
    assert error.value.key == key
    assert str(error.value).startswith(f"{key}: expected")


def test_a_message_names_other_arguments_by_their_names():
    with pytest.raises(ConfigError) as error:
        ConcurrentLearningEstimator(1, theta_min=-1.0)
    assert "with theta_max" in error.value.expected and "estimator." not in str(error.value)
    with pytest.raises(ConfigError) as error:
        RBFBasis(2, high=-2.0)
    assert "above low" in error.value.expected and "basis." not in str(error.value)


@pytest.mark.parametrize("overrides, key", [
    (["critic.gamma_c=-1"], "critic.gamma_c"),
    # the critic's check of its basis, on the polynomial key that sets the features that do not vanish
    (["basis.terms=['x1','x2^2','x3^2']"], "basis.terms"),
    (["basis=polynomial", "basis.degrees=[1,2]"], "basis.degrees"),
    # a value another key's interpolation brings (batch.theta: ${theta_range}) is named on the key it was set on
    (["batch=monte_carlo", "theta_range=[[1,2]]"], "theta_range"),
    (["batch=monte_carlo", "batch.theta=[[2,1],[0.5,1.5]]"], "batch.theta"),
    (["estimator.theta_min=[-1,0.1]"], "estimator.theta_min"),
    (["solver=rk4", "solver.options.step_size=0"], "solver.options.step_size"),
    (["batch.success.metric=luck"], "batch.success.metric"),
    (["limits.error_ratio=0"], "limits.error_ratio"),
    (["experiment=ibvs_paper", "camera.focal_length=-1"], "camera.focal_length"),
    (["experiment=ibvs_paper", "controller=classic_ibvs", "controller.policy.gain=0"], "controller.policy.gain"),
    # values a sweep over every key found accepted, or refused on another key (the run went on without probing,
    # with a NaN control, or without control of its position; the probe's error named amplitudes for phases)
    (["probing=sines", "probing.frequencies=[]"], "probing.frequencies"),
    (["probing=sines", "probing.phases=[1,2]"], "probing.phases"),
    (["plant.a=0"], "plant.a"),
    (["estimator.projection_band=2"], "estimator.projection_band"),
    (["experiment=ibvs_paper", "controller=classic_ibvs", "controller.policy.gain=inf"], "controller.policy.gain"),
    (["experiment=ibvs_paper", "controller=classic_ibvs", "controller.policy.depth=fixed",
      "controller.policy.inverse_depth=abc"], "controller.policy.inverse_depth"),
    (["experiment=ibvs_paper", "controller=classic_ibvs", "controller.policy.depth=fixed",
      "controller.policy.inverse_depth=[[1]]"], "controller.policy.inverse_depth"),
    # bool keys: OmegaConf's bool took these for true (config_schema.check_flags), in nested settings too
    (["solver.per_run=2"], "solver.per_run"),
    (["evaluate.enabled=1"], "evaluate.enabled"),
    (["batch.nominal_first=null"], "batch.nominal_first"),
    (["experiment=ibvs_paper", "plant.per_point_depth=on"], "plant.per_point_depth"),
    (["basis=mlp", "basis.calibrate=yes"], "basis.calibrate"),
])
def test_the_builder_adds_the_config_key(overrides, key):
    with pytest.raises(ConfigError) as error:
        aac.build(aac.compose(*overrides))
    assert error.value.key == key


# --- the constructors: defaults, annotations and their documentation ---------------------------------------------

CONFIGURABLE = [WheeledMobileRobot, ImageBasedVisualServo, LinearDriftFree, PinholeCamera, PolynomialBasis, RBFBasis,
                MLPBasis, Critic, Actor, ConcurrentLearningEstimator, Cost, PaperProbe, SinesProbe, ClassicIBVS, Limits,
                SolverSettings, BatchSpec, SuccessCriterion]


def parameters(cls):
    return {name: p for name, p in inspect.signature(cls).parameters.items()
            if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)}


def documented(cls):
    """The numpydoc Parameters section of the class docstring: [(name, type, description)]."""
    lines = inspect.getdoc(cls).splitlines()
    start = lines.index("Parameters")
    assert set(lines[start + 1]) == {"-"}
    entries = []
    for line, following in zip(lines[start + 2:], lines[start + 3:] + [""]):
        if line and not line.startswith(" "):
            assert not set(following) == {"-"}, f"{cls.__name__}: a section after Parameters"
            name, colon, kind = line.partition(" : ")
            assert colon and kind, f"{cls.__name__}: {line!r} is not a 'name : type' line"
            entries.append([name, kind, ""])
        elif line.strip():
            assert entries, line
            entries[-1][2] += line.strip() + " "
    return [(name, kind, text.strip()) for name, kind, text in entries]


@pytest.mark.parametrize("cls", CONFIGURABLE, ids=lambda cls: cls.__name__)
def test_every_constructor_argument_is_documented_and_annotated(cls):
    entries = documented(cls)
    assert [name for name, _, _ in entries] == list(parameters(cls))
    for name, kind, text in entries:
        assert text.endswith("."), f"{cls.__name__}.{name}: {text!r}"
        assert parameters(cls)[name].annotation is not inspect.Parameter.empty, f"{cls.__name__}.{name}"
    assert not inspect.getdoc(cls).startswith("Parameters")  # the summary line stays first


def test_no_probe_takes_nothing():
    assert parameters(NoProbe) == {} and inspect.getdoc(NoProbe)


@pytest.mark.parametrize("cls, defaults", [
    (Critic, dict(gamma_c=1.0, c1=1.0, c2=100.0, gamma=None, initial_weights=0.0, weight_bound=1e4)),
    (Actor, dict(gamma_a=0.01, gamma_a2=1.0, initial_weights=0.0, weight_bound=1e4)),
    (ConcurrentLearningEstimator, dict(gamma_theta=0.01, k_cl=50.0, sigma2=0.01, theta_hat0=1.0, theta_min=0.1,
                                       theta_max=10.0, projection_band=0.01, stack_size=20, dt_stack=0.1,
                                       derivative="central", derivative_step=1e-3, fe_threshold=1e-3)),
    (SinesProbe, dict(amplitudes=0.1, frequencies=(1.0, 2.3, 3.7), phases=0.0, decay=0.0, t_off=None)),
    (Cost, dict(Q=1.0, R=1.0)),
    (PinholeCamera, dict(focal_length=800.0, principal_point=(500.0, 500.0), image_size=(1000.0, 1000.0))),
    (SolverSettings, dict(method="dopri5", rtol=1e-7, atol=1e-9, continued=True, compile=False)),
    (SuccessCriterion, dict(metric="final_state_error", tolerance=0.1)),
])
def test_signatures_hold_the_defaults(cls, defaults):
    assert {name: parameters(cls)[name].default for name in defaults} == defaults
    assert all(parameters(cls)[name].default is not inspect.Parameter.empty for name in defaults)


def test_required_arguments_are_the_injected_ones():
    required = {cls.__name__: [name for name, p in parameters(cls).items() if p.default is inspect.Parameter.empty]
                for cls in CONFIGURABLE}
    assert {name: names for name, names in required.items() if names} == {
        "PolynomialBasis": ["n_inputs"], "RBFBasis": ["n_inputs"], "MLPBasis": ["n_inputs"], "Critic": ["basis"],
        "Actor": ["basis", "R"], "ConcurrentLearningEstimator": ["n_params"], "Cost": ["n", "m"]}
    assert SolverSettings().options == {} and BatchSpec().success == SuccessCriterion()


def test_sequence_defaults_are_immutable():
    for cls in CONFIGURABLE:
        for name, p in parameters(cls).items():
            assert not isinstance(p.default, (list, dict, set)), f"{cls.__name__}.{name}"


@pytest.mark.parametrize("key", ["state", "weights", "theta_hat", "error_ratio"])
@pytest.mark.parametrize("value", ["1e6", True, None, -1.0, float("nan")])
def test_limits_refuse_a_bound_that_is_no_positive_number_on_its_key(key, value):
    with pytest.raises(ConfigError, match=f"^{key}: expected a positive bound"):
        Limits(**{key: value})


@pytest.mark.parametrize("key, part", [("state", "x"), ("weights", "Wc"), ("weights", "Wa"),
                                       ("theta_hat", "theta_hat")])
def test_an_infinite_bound_still_catches_a_non_finite_part(key, part):
    """inf is no bound on the norm, and a part that turned non-finite diverges all the same (inf <= inf had let an
    infinite Wc through)."""
    limits = Limits(**{key: math.inf})
    samples = {name: torch.zeros(2, 3, size) for name, size in [("x", 3), ("Wc", 4), ("Wa", 4), ("theta_hat", 2)]}
    samples["xbar"] = samples["x"].clone()
    assert not limits.exceeded(samples).any()
    samples[part][1, 2, 0] = math.inf
    assert limits.exceeded(samples).tolist() == [[False] * 3, [False, False, True]]
    bad, reasons = limits.check(samples)
    assert bad.tolist() == limits.exceeded(samples).tolist() and f"non-finite {part}" in reasons[1]


@pytest.mark.parametrize("value", ["3", b"3", True])
def test_a_count_given_as_a_string_or_a_bool_is_refused(value):
    with pytest.raises(ConfigError, match="^max_samples: expected an integer"):
        OutputSettings(max_samples=value)


def test_an_errors_got_part_gives_a_tensor_or_an_array_as_its_shape_and_dtype():
    import numpy as np

    from aac_torch.errors import described

    assert described(torch.zeros(2, 3, dtype=torch.float32)) == "(2, 3) in float32"
    assert described(np.zeros((4,), dtype=np.int64)) == "(4,) in int64"
    assert described([1.0, 2.0]) == "list" and described(None) == "NoneType"
