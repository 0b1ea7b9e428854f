"""The structured schemas of aac_torch/config_schema.py: every option composes with its own, and an unknown key or a
value of the wrong type fails at composition, through the CLI as one line naming the key (exit code 2)."""

import dataclasses
from typing import Any, Optional, Sequence

import pytest
from omegaconf import OmegaConf
from omegaconf.errors import ConfigKeyError, ValidationError

from aac_torch import compose
from aac_torch.config_schema import SCHEMAS, CriticConf, schema


def composed(*overrides):
    return compose(*overrides)


BatchConf, SolverConf = SCHEMAS["batch"]["single"], SCHEMAS["solver"]["torchdiffeq"]


def test_a_schema_is_the_signature_of_its_class():
    """Typed fields for float, int, str (and their | None), Any for the rest, a bool untyped and listed as a flag
    (OmegaConf's bool took 2 and "yes" for true: the builder checks flags, check_flags), the signature's defaults,
    and no field for an argument the builder injects."""

    class Example:
        """An example."""

        def __init__(self, n_inputs: int, gain: float = 2.0, count: int = 3, name: str = "a", on: bool = True,
                     rate: float | None = None, table: float | Sequence[float] = (1.0, 2.0), required: float = 0.0):
            pass

    made = schema(Example, injected=["n_inputs"])
    fields = {item.name: item for item in dataclasses.fields(made)}
    assert list(fields) == ["_target_", "gain", "count", "name", "on", "rate", "table", "required"]
    assert fields["_target_"].default.endswith("Example")
    kinds = (fields["gain"].type, fields["count"].type, fields["name"].type, fields["on"].type)
    assert kinds == (float, int, str, Any) and made.__aac_flags__ == {"on": False}
    assert fields["rate"].type == Optional[float] and fields["table"].type == Any
    node = OmegaConf.structured(made)
    assert (node.gain, node.count, node.name, node.on, node.rate, list(node.table)) == (2.0, 3, "a", True, None,
                                                                                       [1.0, 2.0])
    with pytest.raises(ValidationError):
        OmegaConf.merge(node, {"count": 2.5})


@pytest.mark.parametrize("basis", ["rbf", "mlp"])
def test_an_interpolation_composes_into_a_typed_field(basis):
    assert composed("seed=7", f"basis={basis}").basis.seed == 7  # seed: int = ${seed}


@pytest.mark.parametrize("schema, node, error", [
    (CriticConf, {"gama_c": 1.0}, ConfigKeyError),
    (SolverConf, {"rtoll": 1.0e-6}, ConfigKeyError),
    (BatchConf, {"success": {"tolerence": 0.1}}, ConfigKeyError),
    (CriticConf, {"gamma_c": "fast"}, ValidationError),
    (BatchConf, {"size": 2.5}, ValidationError),
])
def test_a_schema_rejects_an_unknown_key_or_a_wrong_type(schema, node, error):
    with pytest.raises(error):
        OmegaConf.merge(OmegaConf.structured(schema), node)


BAD_INPUTS = [
    (["plant.a=big"], "plant.a", "could not be converted to Float"),
    (["critic.gama_c=1"], "critic.gama_c", "not in 'CriticConf'"),
    (["critic.gamma_c=fast"], "critic.gamma_c", "could not be converted to Float"),
    (["solver.rtoll=1"], "solver.rtoll", "not in 'SolverSettingsConf'"),
    (["batch.size=two"], "batch.size", "could not be converted to Integer"),
    (["output.tensorboard=maybe"], "output.tensorboard", "expected true or false, got 'maybe'"),  # as it is built
    (["basis=rbf", "basis.symmetric=2"], "basis.symmetric", "expected true or false, got 2"),  # OmegaConf: true
    (["estimator.stack_size=2.5"], "estimator.stack_size", "could not be converted to Integer"),
    (["experiment=ibvs_paper", "controller=classic_ibvs", "controller.policy.gian=1"], "controller.policy.gian",
     "not in 'ClassicIBVSConf'"),
    (["plant=unicycle"], "plant", "options: ibvs, linear, wmr"),
]


@pytest.mark.parametrize("overrides, key, expected", BAD_INPUTS, ids=[case[0][-1] for case in BAD_INPUTS])
def test_composition_error_is_one_line_naming_the_key(aac_cli, overrides, key, expected):
    line = aac_cli(*overrides).config_error_line()  # the CLI's code in this process: tests/test_cli.py starts one
    assert line.startswith(f"aac-run: config error: {key}: ") and expected in line, line


def test_a_typo_in_a_yaml_file_names_the_key_and_the_file(aac_run, tmp_path):
    plant = tmp_path / "conf" / "plant"  # the folder aac_run runs in: --config-dir adds it to conf/
    plant.mkdir(parents=True)
    (plant / "typo.yaml").write_text("defaults:\n  - /schema/plant/wmr@_here_\n  - _self_\n\n"
                                     "_target_: aac_torch.plants.WheeledMobileRobot\nbb: 1.0\n")
    line = aac_run("--config-dir", "conf", "plant=typo").config_error_line()
    assert line == "aac-run: config error: plant.bb: Key 'bb' not in 'WheeledMobileRobotConf' (in plant/typo.yaml)"
