"""The structured schemas of aac_torch/config_schema.py: every option composes with its own, and an unknown key or a
value of the wrong type fails at composition, through the CLI as one line naming the key (exit code 2)."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from omegaconf.errors import ConfigKeyError, ValidationError

from aac_torch.cli import CONFIG_DIR
from aac_torch.config_schema import SCHEMAS, BatchConf, CriticConf, SolverConf


def composed(*overrides):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base=None):
        return compose(config_name="config", overrides=list(overrides))


OPTIONS = sorted((path.parent.name, path.stem) for path in Path(CONFIG_DIR).glob("*/*.yaml"))
# options that go with an experiment other than the default wmr_paper, whose plant keys (a, b) they lack
NEEDS = {("plant", "ibvs"): ["experiment=ibvs_paper"], ("plant", "linear"): ["experiment=linear_optimal"],
         ("controller", "classic_ibvs"): ["experiment=ibvs_paper"]}


@pytest.mark.parametrize("group, option", OPTIONS, ids=[f"{group}={option}" for group, option in OPTIONS])
def test_every_option_composes_with_its_schema(group, option):
    cfg = composed(*NEEDS.get((group, option), []), f"{group}={option}")
    assert OmegaConf.get_type(cfg).__name__ == "Config"
    if f"schema/{group}" in SCHEMAS:  # experiment and hparams_search are _global_: they set the nodes of others
        assert OmegaConf.get_type(cfg[group]) in SCHEMAS[f"schema/{group}"].values(), f"{group}/{option}.yaml"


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
    (["solver.rtoll=1"], "solver.rtoll", "not in 'SolverConf'"),
    (["batch.size=two"], "batch.size", "could not be converted to Integer"),
    (["output.tensorboard=maybe"], "output.tensorboard", "not a valid bool"),
    (["estimator.stack_size=2.5"], "estimator.stack_size", "could not be converted to Integer"),
    (["experiment=ibvs_paper", "controller=classic_ibvs", "controller.policy.gian=1"], "controller.policy.gian",
     "not in 'ClassicIBVSConf'"),
    (["plant=unicycle"], "plant", "options: ibvs, linear, wmr"),
]


@pytest.mark.parametrize("overrides, key, expected", BAD_INPUTS, ids=[case[0][-1] for case in BAD_INPUTS])
def test_composition_error_is_one_line_naming_the_key(aac_run, overrides, key, expected):
    line = aac_run(*overrides).config_error_line()
    assert line.startswith(f"aac-run: config error: {key}: ") and expected in line, line


def test_a_typo_in_a_yaml_file_names_the_key_and_the_file(aac_run, tmp_path):
    plant = tmp_path / "conf" / "plant"  # the folder aac_run runs in: --config-dir adds it to conf/
    plant.mkdir(parents=True)
    (plant / "typo.yaml").write_text("defaults:\n  - /schema/plant/wmr@_here_\n  - _self_\n\n"
                                     "_target_: aac_torch.plants.WheeledMobileRobot\nbb: 1.0\n")
    line = aac_run("--config-dir", "conf", "plant=typo").config_error_line()
    assert line == "aac-run: config error: plant.bb: Key 'bb' not in 'WheeledMobileRobotConf' (in plant/typo.yaml)"
