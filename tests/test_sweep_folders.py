"""hydra.sweep.subdir read against the keys a sweep varies, before any job runs (aac_torch/sweep_folders.py): each
case composes the config as aac-run does and says whether two jobs would share a folder, and which key says so."""

from __future__ import annotations

import itertools

import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf

import aac_torch as aac
from aac_torch.sweep_folders import subdir_collision


def _collision(sweep: list[str], fixed: list[str]) -> str | None:
    config = aac.compose(*fixed, return_hydra_config=True)
    return subdir_collision(OmegaConf.to_container(config, resolve=False), [*sweep, *fixed])


NUM = "${hydra.job.num}"
LEFT = "left to the jobs"  # not refused, because not read: the jobs of a launcher of this process check their folder
# (sweep, fixed overrides, None where every job gets a folder of its own, LEFT, or a fragment of the reason)
CASES = [
    (["critic.gamma_c=5,10"], [], None),  # conf/config.yaml's subdir: the job's number and overrides
    (["critic.gamma_c=5,10"], ["hydra.sweep.subdir=s${seed}"], "depends on none of the swept keys (critic.gamma_c)"),
    (["critic.gamma_c=5,10"], ["hydra.sweep.subdir=s${critic.gamma_c}"], None),
    (["critic.gamma_c=5,10", "seed=0,1"], ["hydra.sweep.subdir=s${critic.gamma_c}"], "does not depend on seed"),
    (["critic.gamma_c=5,10", "seed=7"], ["hydra.sweep.subdir=s${critic.gamma_c}"], None),  # seed is not swept
    (["seed=1,1"], ["hydra.sweep.subdir=s${seed}"], "seed sweeps one value twice"),
    (["seed=1,1"], [f"hydra.sweep.subdir={NUM}_${{seed}}"], None),
    (["critic.gamma_c=range(2)"], ["hydra.sweep.subdir=s${critic.gamma_c}"], None),
    (["critic.gamma_c=choice(5)"], ["hydra.sweep.subdir=one"], None),  # a sweep of one job
    (["critic.gamma_c=5,10"], ["hydra.sweep.subdir=${hydra.job.override_dirname}"], None),
    (["critic.gamma_c=5,10", "seed=0,1"], ["hydra.sweep.subdir=${hydra.job.override_dirname}",
                                           "hydra.job.config.override_dirname.exclude_keys=[seed]"],
     "does not depend on seed"),
    (["basis=polynomial,rbf"], ["hydra.sweep.subdir=${hydra.runtime.choices.basis}"], None),
    (["basis=polynomial,rbf"], ["hydra.sweep.subdir=${basis._target_}"], None),  # within the group's package
    (["basis=polynomial,rbf"], ["hydra.sweep.subdir=${seed}"], "depends on none of the swept keys (basis)"),
    (["experiment=wmr_paper,ibvs_paper"], ["hydra.sweep.subdir=${seed}"], LEFT),  # a _global_ group may set any key
    (["experiment=wmr_paper,ibvs_paper"], ["hydra.sweep.subdir=${hydra.job.name}"], "none of the swept keys"),
    (["critic.gamma_c=5,10"], ["+name=${seed}_${critic.gamma_c}", "hydra.sweep.subdir=${name}"], None),  # followed
    (["critic.gamma_c=5,10"], ["+name=${seed}", "hydra.sweep.subdir=${name}"], "none of the swept keys"),
    (["critic.gamma_c=5,10"], [f"+name={NUM}", "hydra.sweep.subdir=${name}"], None),
    (["critic.gamma_c=5,10"], ["hydra.sweep.subdir=${now:%H}"], LEFT),  # a resolver
    (["critic.gamma_c=5,10"], ["hydra.sweep.subdir=s${oc.select:seed}"], LEFT),
    (["critic.gamma_c=5,10"], ["hydra/sweeper=optuna", "hydra.sweep.subdir=s${seed}"], "none of the swept keys"),
    (["critic.gamma_c=5,10", "seed=0,1"], ["hydra/sweeper=optuna", "hydra.sweep.subdir=s${seed}"], LEFT),
]


@pytest.mark.parametrize("sweep, fixed, reason", CASES)
def test_a_subdir_is_refused_where_two_jobs_would_share_its_folder(sweep, fixed, reason):
    found = _collision(sweep, fixed)
    if reason in (None, LEFT):
        assert found is None
    else:
        assert found is not None and reason in found, found
        assert found.startswith("expected a folder name that differs per job, such as ${hydra.job.num}, got ")


@pytest.mark.parametrize("sweep, fixed, reason", [case for case in CASES if case[2] != LEFT])
def test_the_verdict_is_that_of_every_job_s_resolved_subdir(sweep, fixed, reason):
    """The basic sweeper's jobs, each composed and its subdir resolved as Hydra resolves it (num and override_dirname
    as Hydra sets them): two resolve alike exactly where the check refuses the subdir."""
    parsed = OverridesParser.create().parse_overrides(sweep)
    jobs = itertools.product(*[[f"{o.get_key_element()}={value}" for value in o.sweep_string_iterator()]
                               if o.is_sweep_override() else [o.input_line] for o in parsed])
    folders = []
    for num, job in enumerate(jobs):
        config = aac.compose(*job, *fixed, return_hydra_config=True)
        excluded = set(config.hydra.job.config.override_dirname.exclude_keys)
        dirname = ",".join(sorted(line for line in job if line.split("=")[0].lstrip("+") not in excluded))
        OmegaConf.update(config, "hydra.job.num", num, force_add=True)
        OmegaConf.update(config, "hydra.job.override_dirname", dirname, force_add=True)
        folders.append(str(config.hydra.sweep.subdir))
    assert (len(set(folders)) < len(folders)) is (reason is not None), folders
