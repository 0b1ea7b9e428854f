"""Running an :class:`~aac_torch.experiment.Experiment`: simulate, then (only when asked) write its run folder.

A run folder is the contract of docs/cli.md: ``metrics.json``, ``trajectory.npz``, ``tb/`` (TensorBoard events),
``figures/*.png`` and ``.hydra/config.yaml``; a grid run (``batch.grid``) adds ``grid.csv`` and its maps,
``figures/grid_<metric>.png``. :func:`load_run` reads one back.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from aac_torch import forked
from aac_torch.checkpoint import Checkpoint
from aac_torch.errors import ConfigError, one_line
from aac_torch.interrupts import held_interrupts
from aac_torch.experiment import Experiment, build
from aac_torch.metrics import run_metrics
from aac_torch.grid import grid_table
from aac_torch.optimality import Assessment, assess
from aac_torch.outputs.best_effort import BestEffortLogger, CheckpointSaver
from aac_torch.outputs.records import read_trajectory, write_metrics, write_table, write_trajectory
from aac_torch.outputs.settings import is_progress_setting
from aac_torch.run_dir import written_by_this_run
from aac_torch.simulation import SimulationResult, simulate
from aac_torch.timings import Timings
from aac_torch.torch_settings import default_dtype


@dataclass
class Result:
    """What a run gives back.

    Attributes
    ----------
    metrics : dict
        The final figures and status, as metrics.json holds them.
    trajectory : dict of numpy.ndarray
        The sampled signals, as trajectory.npz holds them: ``t`` (T,) and the others batch first, (B, T, ...).
    config : DictConfig or None
        The composed config of the run (None for an experiment built by hand and not written).
    output_dir : Path or None
        The run folder, where one was written or read.
    simulation : SimulationResult or None
        The samples and final state as tensors (None for a run read back by :func:`load_run`).
    """

    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray]
    config: DictConfig | None = None
    output_dir: Path | None = None
    simulation: SimulationResult | None = None


def progress_bar(setting: Any, t_final: float) -> Any:
    """A tqdm bar over simulated time, shown as ``output.progress`` says (auto: only on a terminal)."""
    from tqdm import tqdm  # noqa: PLC0415 - only a run that shows one pays for the import

    show = sys.stderr.isatty() if setting == "auto" else bool(setting)
    return tqdm(total=float(t_final), unit="s", desc="simulated", leave=False, disable=not show,
                bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]")


CHECKPOINT = "checkpoint.pt"  # in the run folder, while the run can go on
log = logging.getLogger("aac_torch")
POLICY = "policy.npz"  # the learned policy's rollouts (evaluate.enabled), beside optimal.npz
OUTPUTS_FAILED = "writing the outputs failed"  # how metrics.json's message starts for an error after the integration


def run(experiment: Experiment, output_dir: str | Path | None = None, *, progress: Any = None,
        hparams: Mapping[str, Any] | None = None, resume: Checkpoint | None = None,
        simulated: SimulationResult | None = None, timings: Timings | None = None,
        drawing: forked.Prepared | None = None) -> Result:
    """Simulate ``experiment`` and return its :class:`Result`; with ``output_dir``, also write the run folder.

    Parameters
    ----------
    experiment : Experiment
        What :func:`aac_torch.build` made (or one assembled by hand).
    output_dir : str or Path, optional
        The run folder to write (created if need be): TensorBoard events while the run goes (``output.tensorboard``),
        then metrics.json, trajectory.npz, figures (``output.figures``) and, for a run built from a config that
        Hydra has not recorded there, ``.hydra/config.yaml``. None writes nothing.
    progress : bool, "auto" or a tqdm-like object, optional
        A progress bar over simulated time; None takes ``output.progress``.
    hparams : mapping, optional
        Key -> value pairs shown beside the final metrics in TensorBoard's HParams tab (the CLI gives its overrides).
    resume : Checkpoint, optional
        Go on from this checkpoint of the same experiment (see :func:`resume`) instead of starting at t = 0.
    simulated : SimulationResult, optional
        The experiment's integration, done already (its run in a batch of several experiments:
        :func:`aac_torch.batched.run_together`): only the metrics and the outputs are made, and TensorBoard gets the
        samples at once.
    timings : Timings, optional
        The phases timed before the call (``aac-run``'s import, compose and build), which the run's own go after in
        ``metrics["timings"]`` (:mod:`aac_torch.timings`); by default a new one, started at the call.
    drawing : forked.Prepared, optional
        The process that draws the figures, from :func:`drawing_process` (``aac-run`` forks one before Hydra
        composes); by default one is forked at the call, to import matplotlib while the run integrates. The run
        uses it once and ends it.

    With ``output_dir``, an interrupted run leaves ``checkpoint.pt`` there (and ``output.checkpoint_every`` writes
    one as the run goes); a run that ends removes it. Torch's thread count, default dtype and global random state
    are as they were when it returns.
    """
    if not isinstance(experiment, Experiment):
        raise ConfigError("experiment", "an Experiment (aac.build(cfg) makes one from a composed config)",
                          type(experiment).__name__)
    # each checked before anything is written: a wrong one had failed deep inside, a folder with tb/ only left
    for name, value, kind, what in [("output_dir", output_dir, (str, os.PathLike), "a folder's path"),
                                    ("hparams", hparams, Mapping, "a mapping of names to values"),
                                    ("resume", resume, Checkpoint, "a Checkpoint (aac.resume takes a run folder)"),
                                    ("simulated", simulated, SimulationResult, "a SimulationResult (aac.simulate's)")]:
        if value is not None and not isinstance(value, kind):
            raise ConfigError(name, f"{what}, or None", type(value).__name__)
    if output_dir is not None and Path(output_dir).exists() and not Path(output_dir).is_dir():
        raise ConfigError("output_dir", "a folder's path (a file is there)", str(output_dir))
    if not (progress is None or is_progress_setting(progress) or hasattr(progress, "update")):
        raise ConfigError("progress", 'true, false, "auto" or a tqdm-like object (with update), or None',
                          repr(progress))
    with default_dtype(experiment.dtype), torch.random.fork_rng(devices=[]):
        return _run(experiment, None if output_dir is None else Path(output_dir), progress, hparams or {}, resume,
                    simulated, Timings() if timings is None else timings, drawing)


def resumable(path: str | Path) -> tuple[Experiment, Checkpoint | None, dict[str, Any]]:
    """What :func:`resume` runs: the experiment built from the run folder's recorded config, its checkpoint (None
    for a run interrupted before it had one: before its integration started, or a job of a batched sweep, whose
    checkpoint would be the whole batch's; it starts over, to the same result), and the overrides it was launched
    with (for TensorBoard's HParams).

    Raises
    ------
    FileNotFoundError
        Where ``path`` has no recorded config, or no checkpoint and no ``metrics.json`` that says it was
        interrupted (the run ended, or is running still, or was killed before its first checkpoint).
    ValueError
        Where the checkpoint file is not one.
    """
    folder = Path(path)
    config_file, overrides_file = folder / ".hydra" / "config.yaml", folder / ".hydra" / "overrides.yaml"
    if not config_file.is_file():
        raise FileNotFoundError(f"{folder}: not a run folder (no .hydra/config.yaml)")
    saved = folder / CHECKPOINT
    if not saved.is_file():
        status = _recorded_status(folder)
        if status is None:
            raise FileNotFoundError(f"{folder}: no {CHECKPOINT} to go on from, nor a metrics.json that says how the "
                                    "run ended (it is running still, or was killed before its first checkpoint: "
                                    "output.checkpoint_every writes them as it goes)")
        if status != "interrupted":
            raise FileNotFoundError(f"{folder}: no {CHECKPOINT} to go on from (the run ended: its metrics.json says "
                                    f"status {status!r})")
    config = OmegaConf.load(config_file)  # first: a damaged record is said before a damaged checkpoint
    checkpoint = Checkpoint.load(saved) if saved.is_file() else None
    # the config the run was checkpointed under: a run refused the folder writes its .hydra/ before it can tell, and
    # a run killed never put its own back (the resume does, once the folder is its: _put_back_config)
    experiment = build(config if checkpoint is None or checkpoint.config is None
                       else OmegaConf.create(checkpoint.config))
    if _sweep_job(folder):  # a sweep's job goes on as one (output.figures: auto draws none, as its siblings)
        experiment.output = experiment.output.in_sweep()
    if checkpoint is not None and checkpoint.hparams is not None:
        hparams = dict(checkpoint.hparams)
    else:
        overrides = OmegaConf.to_container(OmegaConf.load(overrides_file)) if overrides_file.is_file() else []
        hparams = dict(str(item).split("=", 1) for item in overrides if "=" in str(item))
    return experiment, checkpoint, hparams


def _noted(message: str, *outputs: CheckpointSaver | BestEffortLogger | None) -> str:
    """The run's message, with what went wrong with the outputs written as it went (the run went on without them)."""
    return "; ".join(filter(None, [message, *(output.failure for output in outputs if output is not None)]))


def _recorded_status(folder: Path) -> str | None:
    """The status the run folder's metrics.json records; None without one that reads."""
    try:
        return str(json.loads((folder / "metrics.json").read_text())["status"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _sweep_job(folder: Path) -> bool:
    """Whether the run folder is a job of a sweep (``aac-run -m``), as its .hydra/hydra.yaml records."""
    recorded = folder / ".hydra" / "hydra.yaml"
    if not recorded.is_file():
        return False
    return str(OmegaConf.select(OmegaConf.load(recorded), "hydra.mode", default="")) == "MULTIRUN"


def resume(path: str | Path, *, progress: Any = None) -> Result:
    """Go on with the interrupted (or checkpointed) run in folder ``path`` from its checkpoint.pt, as configured,
    writing into the same folder; the result, metrics.json and trajectory.npz are those of the run never stopped
    (the wall time adds up both parts). TensorBoard gets the samples from the checkpoint's time on, again for those
    between it and the interruption. An interrupted run without a checkpoint starts over (:func:`resumable`)."""
    experiment, checkpoint, hparams = resumable(path)
    return run(experiment, path, progress=progress, hparams=hparams, resume=checkpoint)


def _run(experiment: Experiment, output_dir: Path | None, progress: Any, hparams: Mapping[str, Any],
         resume: Checkpoint | None, simulated: SimulationResult | None, timings: Timings,
         drawing: forked.Prepared | None) -> Result:
    with written_by_this_run(output_dir) if output_dir is not None else contextlib.nullcontext():
        if output_dir is not None:  # a resume's own earlier part: what it writes again goes, metrics.json stays
            _clear_earlier_run(output_dir, **({} if resume is None else {"keep": RESUMED_KEEPS, "warn": False}))
        if output_dir is not None and resume is not None and resume.config is not None:
            _put_back_config(output_dir, resume.config)
        if drawing is None and output_dir is not None and experiment.output.draws_figures:
            drawing = drawing_process(experiment)
        with drawing if drawing is not None else contextlib.nullcontext():
            return _run_drawing(experiment, output_dir, progress, hparams, resume, simulated, timings, drawing)


def _put_back_config(folder: Path, config: str) -> None:
    """The resumed run's ``.hydra/config.yaml`` made the config it was checkpointed under (``config``, YAML), where
    another writer changed it (a run refused the folder, while this one was killed)."""
    recorded = folder / ".hydra" / "config.yaml"
    own = OmegaConf.create(config)
    if recorded.is_file() and OmegaConf.to_container(OmegaConf.load(recorded)) == OmegaConf.to_container(own):
        return
    log.warning("%s was not the config the run was checkpointed under (another run wrote it): the run's own, from "
                "%s, is put back and resumed", recorded, CHECKPOINT)
    recorded.parent.mkdir(exist_ok=True)
    OmegaConf.save(own, recorded)


# what a run writes into its folder (README "What a run writes"), but Hydra's record (.hydra/) and log: files, then
# folders
RUN_FILES = ("metrics.json", "trajectory.npz", "optimal.npz", POLICY, "grid.csv", CHECKPOINT)
RUN_FOLDERS = ("figures", "tb")
# what a resume keeps of its run's earlier part: the record that it was interrupted (a resume stopped before it
# writes its own is resumed again), the checkpoint it goes on from and the events it appends to; the rest is written
# again at its end, and a resume stopped while it writes had left the earlier part's trajectory and figures beside
# the later part's metrics
RESUMED_KEEPS = ("metrics.json", CHECKPOINT, "tb")


def _clear_earlier_run(folder: Path, keep: tuple[str, ...] = (), warn: bool = True) -> None:
    """A run started afresh in a folder where another run wrote: that run's outputs go, so that the folder
    describes this run alone (its figures, policy.npz and TensorBoard events had stayed beside this run's metrics,
    and its figures went into this run's events); a resume's earlier part: all but ``keep``. Only what a run
    writes, as it writes it: a folder in a file's place, or anything else, stays."""
    files = [name for name in RUN_FILES
             if name not in keep and (folder / name).is_file() and not (folder / name).is_symlink()]
    folders = [name for name in RUN_FOLDERS
               if name not in keep and (folder / name).is_dir() and not (folder / name).is_symlink()]
    if not files and not folders:
        return
    if warn:
        log.warning("%s held the outputs of an earlier run (%s): this run's replace them", folder,
                    ", ".join(files + folders))
    for name in files:
        (folder / name).unlink()
    for name in folders:
        shutil.rmtree(folder / name)


def drawing_process(experiment: Experiment | None = None) -> forked.Prepared:
    """A process forked now to draw a run's figures later (:class:`aac_torch.forked.Prepared`), which imports
    matplotlib meanwhile: the figures of ``experiment`` as it is now, or, without one, of the experiment it builds
    from the config it is sent (``aac-run`` forks it before Hydra composes the config). Pass it to :func:`run`. A
    process that makes a second one (a sweep's jobs) imports matplotlib itself first, once, for all that follow."""
    if _DRAWING_PROCESSES:  # a process's second run and on (a sweep's jobs): matplotlib imported once, here, and
        import aac_torch.outputs.figures  # noqa: F401, PLC0415 - so that every later figures' process has it
    _DRAWING_PROCESSES.append(True)
    return forked.Prepared(_prepare_drawing, functools.partial(_draw_in_process, experiment))


_DRAWING_PROCESSES: list[bool] = []  # one per drawing_process of this process


def _prepare_drawing() -> None:
    """The figures' own process: matplotlib imported while the run integrates, and torch on one thread (a thread
    pool is not carried by a fork)."""
    torch.set_num_threads(1)
    import aac_torch.outputs.figures  # noqa: F401, PLC0415 - matplotlib imports slowly


def _draw_in_process(experiment: Experiment | None, config: dict | None, directory: Path,
                     samples: Mapping[str, np.ndarray], optimal: Mapping[str, np.ndarray] | None,
                     policy: Mapping[str, np.ndarray] | None) -> list[Path]:
    """The figures, in the drawing process: of the experiment it had at the fork, or built from ``config`` (the
    run's config, resolved)."""
    if experiment is None:
        if config is None:
            raise ValueError("drawing_process() without an experiment builds the run's from its config, and this "
                             "experiment has none (experiment.config): pass drawing_process(experiment)")
        experiment = build(OmegaConf.create(config))
    with default_dtype(experiment.dtype):  # as in the run's own process
        return _draw_figures(experiment, directory, samples, optimal, policy)


def _draw_figures(experiment: Experiment, directory: Path, samples: Mapping[str, Any],
                  optimal: Mapping[str, np.ndarray] | None, policy: Mapping[str, np.ndarray] | None) -> list[Path]:
    """The run's figures (:func:`aac_torch.outputs.figures.write_figures`)."""
    from aac_torch.outputs import figures  # noqa: PLC0415 - matplotlib imports slowly

    return figures.write_figures(directory, samples, experiment.system, experiment.camera,
                                 settings=experiment.output, optimal=optimal, policy=policy)


def _run_drawing(experiment: Experiment, output_dir: Path | None, progress: Any, hparams: Mapping[str, Any],
                 resume: Checkpoint | None, simulated: SimulationResult | None, timings: Timings,
                 drawing: forked.Prepared | None) -> Result:
    settings = experiment.output
    bar = progress if hasattr(progress, "update") else progress_bar(
        settings.progress if progress is None else progress, experiment.t_final)
    callbacks, tensorboard = [], None
    if output_dir is not None:
        with timings.phase("writing"):  # first: whatever stops the run later, aac.resume finds its config
            _record_folder(output_dir, experiment.config)
        if settings.tensorboard:
            with timings.phase("tensorboard"):
                from aac_torch.outputs.tensorboard import TensorBoardLogger  # noqa: PLC0415 - imports slowly

                tensorboard = BestEffortLogger(TensorBoardLogger(output_dir / "tb", every=settings.tb_every,
                                                                 histogram_every=settings.histogram_every,
                                                                 plant=experiment.system.plant))
                if experiment.config is not None:
                    tensorboard.add_config(OmegaConf.to_yaml(experiment.config, resolve=True))
            callbacks.append(timings.timed("tensorboard", tensorboard))
    checkpoints, saver = {}, None
    if output_dir is not None:  # checkpoints go to the run folder
        recorded = None if experiment.config is None else OmegaConf.to_yaml(experiment.config)
        saver = CheckpointSaver(output_dir / CHECKPOINT, config=recorded, hparams=dict(hparams))
        checkpoints = dict(on_checkpoint=saver, checkpoint_every=settings.checkpoint_every)
    metrics: dict[str, Any] | None = None
    result: SimulationResult | None = None
    try:
        try:
            logged = timings.seconds.get("tensorboard", 0.0)
            with timings.phase("simulate"):
                if simulated is None:
                    result = simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                                      experiment.solver, callbacks=callbacks, progress=bar, limits=experiment.limits,
                                      max_samples=settings.max_samples, resume=resume, **checkpoints)
                else:  # integrated in a batch with other experiments: TensorBoard gets its samples now
                    result = simulated
                    for callback in callbacks:
                        callback(result.samples)
                trajectory = {key: value.detach().cpu().numpy() for key, value in result.samples.items()}
                if output_dir is not None:
                    # with checkpoint_every, the end's checkpoint too, kept until the last output is written: a kill
                    # meanwhile (in the J* solve, in a big trajectory.npz) leaves what aac-run resume= ends it from
                    if result.status == "interrupted" or settings.checkpoint_every is not None:
                        if result.checkpoint is not None:
                            saver(result.checkpoint)
                    else:  # nothing to go on with (the end's checkpoint waits in result.checkpoint)
                        saver.remove()
            timings.add("simulate", -(timings.seconds.get("tensorboard", 0.0) - logged))  # the callback's is TB's
            with timings.phase("metrics"):
                metrics = run_metrics(result, experiment.system, experiment.camera, experiment.batch,
                                      experiment.grid)
                assessment = assess(experiment, result)  # J_policy and J*: null unless evaluate / optimal are enabled
                metrics.update(assessment.metrics)
                if resume is not None:
                    metrics["resumed_from_t"] = float(resume.t)
                message = metrics["message"]  # the run's own: what failed of the outputs is added at each write
            if output_dir is not None:
                metrics["message"] = _noted(message, saver, tensorboard)
                with timings.phase("writing"):
                    if not output_dir.is_dir():  # removed while the run went: its results are not lost with it
                        log.warning("%s was removed while the run went: made again for its outputs", output_dir)
                        _record_folder(output_dir, experiment.config)
                    metrics["timings"] = timings.mapping()
                    write_metrics(output_dir / "metrics.json", metrics)
            if tensorboard is not None:
                with timings.phase("tensorboard"):
                    tensorboard.add_hparams(hparams, metrics)
        finally:
            if bar is not progress:
                bar.close()
            if tensorboard is not None:
                with timings.phase("tensorboard"):
                    tensorboard.close()
        if output_dir is not None:
            _write_outputs(experiment, result, metrics, output_dir, assessment, timings, drawing, trajectory)
            if tensorboard is not None:  # the figures as images, in an event file of their own
                with timings.phase("tensorboard"):
                    tensorboard.add_figures(output_dir / "figures")
        metrics["timings"] = timings.mapping()
        if output_dir is not None:  # again, now that every phase is timed (and TensorBoard's last calls made)
            metrics["message"] = _noted(message, saver, tensorboard)
            write_metrics(output_dir / "metrics.json", metrics)
            if result.status != "interrupted":  # every output is written: the end's checkpoint goes
                saver.remove()
    except KeyboardInterrupt:  # after the integration: what was written stays, and metrics.json says so
        if output_dir is None or result is None:
            raise
        with held_interrupts():  # a second Ctrl-C waits until the checkpoint and the record are written
            # the integration's end: a resume goes on from it without a step and writes the outputs (an interrupted
            # integration's checkpoint is saved already)
            ended = result.status != "interrupted" and result.checkpoint is not None and saver(result.checkpoint)
            if metrics is not None:
                message = (f"interrupted while the outputs were written, after the integration reached t = "
                           f"{metrics['t_final']:.6g} s")
                message += f"; aac-run resume={output_dir} writes them" if ended else ""
                metrics.update(status="interrupted", message=_noted(message, saver, tensorboard))
                write_metrics(output_dir / "metrics.json", metrics)
        if metrics is None:  # no metrics.json yet: the caller records the interruption (aac-run does)
            raise
    except Exception as error:  # a full disk, a figure that fails: metrics.json must not say ok
        if output_dir is None or metrics is None:
            raise
        metrics.update(status="error", message=f"{OUTPUTS_FAILED}, after the integration reached t = "
                                               f"{metrics['t_final']:.6g} s: {one_line(error)}")
        with contextlib.suppress(OSError):  # the disk may refuse this too; the error goes up either way
            write_metrics(output_dir / "metrics.json", metrics)
        raise
    return Result(metrics=metrics, trajectory=trajectory, config=experiment.config, output_dir=output_dir,
                  simulation=result)


def optimal_arrays(assessment: Assessment) -> dict[str, np.ndarray] | None:
    """optimal.npz: the optimal trajectories from each run's x0, t (K,), x (B, K, n), u (B, K, m) (NaN for a run
    whose solve failed); None where no J* was solved for."""
    solutions = assessment.optimal
    if not solutions or all(s is None for s in solutions):
        return None
    shaped = next(s for s in solutions if s is not None)
    blank = lambda array: np.full_like(array, np.nan)  # noqa: E731
    return {"t": shaped.t,
            "x": np.stack([s.x if s is not None and s.ok else blank(shaped.x) for s in solutions]),
            "u": np.stack([s.u if s is not None and s.ok else blank(shaped.u) for s in solutions])}


def _record_folder(output_dir: Path, config: DictConfig | None) -> None:
    """The run folder, with the run's config recorded in ``.hydra/config.yaml`` where nothing is (aac-run's Hydra
    has written it already)."""
    output_dir.mkdir(parents=True, exist_ok=True)
    recorded = output_dir / ".hydra" / "config.yaml"
    if config is not None and not recorded.exists():
        recorded.parent.mkdir(exist_ok=True)
        OmegaConf.save(config, recorded)


def _write_outputs(experiment: Experiment, result: SimulationResult, metrics: dict[str, Any], output_dir: Path,
                   assessment: Assessment | None = None, timings: Timings | None = None,
                   drawing: forked.Prepared | None = None, trajectory: Mapping[str, np.ndarray] | None = None) -> None:
    timings = Timings() if timings is None else timings
    optimal = None if assessment is None else optimal_arrays(assessment)
    policy = None if assessment is None else assessment.policy  # the final policy's rollouts (figures/optimal.png)
    figures = bool(result.samples) and experiment.output.draws_figures
    if figures and drawing is not None:  # the forked process, matplotlib imported, draws while the files are written
        with timings.phase("figures"):  # (a 1024-run batch: 4 s of figures beside 5 s of trajectory.npz)
            config = None if experiment.config is None else OmegaConf.to_container(experiment.config, resolve=True)
            drawing.start(config, output_dir / "figures", trajectory, optimal, policy)
    with timings.phase("writing"):
        compression = experiment.output.compression
        if optimal is not None:
            write_trajectory(output_dir / "optimal.npz", optimal, compression)  # atomically, as trajectory.npz
        if policy is not None:  # which aac-figures reads
            write_trajectory(output_dir / POLICY, policy, compression)
        if result.samples:
            write_trajectory(output_dir / "trajectory.npz", result.samples, compression)
        if result.samples and experiment.grid is not None:  # grid.csv, from what metrics.json holds
            write_table(output_dir / "grid.csv", grid_table(metrics))
    if figures:
        with timings.phase("figures"):
            if drawing is None:
                write_run_figures(experiment, output_dir, result.samples, metrics, optimal, policy)
            else:
                try:
                    drawing.result()
                except forked.ProcessDied as died:  # killed from outside (an OOM kill): the figures drawn here
                    log.warning("the figures' process ended without them (%s): drawn in the run's own process",
                                died.how)
                    _draw_figures(experiment, output_dir / "figures", result.samples, optimal, policy)
                if experiment.grid is not None:
                    _draw_grid_figures(experiment, output_dir, metrics)


def write_run_figures(experiment: Experiment, output_dir: Path, samples: Mapping[str, Any], metrics: Mapping[str, Any],
                      optimal: Mapping[str, np.ndarray] | None = None,
                      policy: Mapping[str, np.ndarray] | None = None) -> list[Path]:
    """A run folder's figures/ in this process: the run's panels (:func:`aac_torch.outputs.figures.write_figures`)
    and, for a grid run, its maps; the files written."""
    written = _draw_figures(experiment, output_dir / "figures", samples, optimal, policy)
    if experiment.grid is not None:
        written += _draw_grid_figures(experiment, output_dir, metrics)
    return written


def _draw_grid_figures(experiment: Experiment, output_dir: Path, metrics: Mapping[str, Any]) -> list[Path]:
    from aac_torch.outputs.grid_figures import write_grid_figures  # noqa: PLC0415 - matplotlib imports slowly

    return write_grid_figures(output_dir / "figures", metrics, settings=experiment.output)


def load_run(path: str | Path) -> Result:
    """A finished run folder (of ``aac-run`` or of :func:`run` with an ``output_dir``) as a :class:`Result`.

    Raises
    ------
    FileNotFoundError
        Where ``path`` holds no metrics.json.
    ValueError
        Where its metrics.json is not a run's (not a JSON object, or without a status), or its trajectory.npz does
        not read (empty, cut short, damaged): on the file, in one line
        (:func:`aac_torch.outputs.records.read_trajectory`).
    ConfigError
        Where ``path`` is not a path.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise ConfigError("path", "a run folder's path", type(path).__name__)
    folder = Path(path)
    metrics_file = folder / "metrics.json"
    if not metrics_file.is_file():
        raise FileNotFoundError(f"{folder}: not a run folder (no metrics.json)")
    try:
        metrics = json.loads(metrics_file.read_text())
    except ValueError as error:  # cut short, or not JSON: the decoder's message names no file
        raise ValueError(f"{metrics_file}: not a readable metrics.json ({one_line(error)})") from None
    if not isinstance(metrics, dict):
        raise ValueError(f"{metrics_file}: not a run's metrics (a JSON {type(metrics).__name__}, not an object)")
    if "status" not in metrics:  # every run's metrics.json says how it ended
        raise ValueError(f"{metrics_file}: not a run's metrics (no status)")
    trajectory_file, config_file = folder / "trajectory.npz", folder / ".hydra" / "config.yaml"
    trajectory = read_trajectory(trajectory_file) if trajectory_file.is_file() else {}
    config = OmegaConf.load(config_file) if config_file.is_file() else None
    return Result(metrics=metrics, trajectory=trajectory, config=config, output_dir=folder)
