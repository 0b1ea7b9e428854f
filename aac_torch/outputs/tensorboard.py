"""Live TensorBoard logging of a run: a callback that writes the samples as they arrive (about every 100).

Steps are simulated time in milliseconds. Tags are namespaced (state/, control/, value/, critic/, actor/,
estimator/, bellman/, cost/); a vector's components are named after the plant's states, inputs and parameters
(``state/x/psi``, ``control/u/omega``, ``estimator/theta_error/a``: :func:`tag_names`), by index where it names none;
with B > 1 run 0 is logged under the plain tag and the batch median under tag + "/median". At the end of a run every
setting of its composed config (flattened keys: :func:`config_hparams`), its config group choices and its status go to
the HParams tab with its final metrics (metrics/<key>), its learning-health warnings (aac_torch/health.py) to the text
"health" and the scalar health/warnings (run 0's count), and its figures, once written, to the Images tab
(:meth:`TensorBoardLogger.add_figures`).
"""

from __future__ import annotations

import json
import math
import re
import statistics
import struct
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np
import torch
import yaml
from omegaconf import DictConfig, OmegaConf
from omegaconf._utils import get_yaml_loader

if TYPE_CHECKING:
    from tensorboard.compat.proto.summary_pb2 import Summary

# TensorBoard's own modules (the writer, its protocol buffers: about 0.06 s) are imported by the logger when one is
# made: metrics.py reads STANDARD_KEYS from here in every run, with TensorBoard on or off.

# sample key -> tag prefix of its components; scalars per run get a tag of their own below
VECTOR_TAGS = {"x": "state/x", "u": "control/u", "probe": "control/probe", "Wc": "critic/Wc", "Wa": "actor/Wa",
               "theta_hat": "estimator/theta_hat", "theta_true": "estimator/theta_true",
               "measurement_noise": "measurement/noise", "input_disturbance": "disturbance/input",
               "state_disturbance": "disturbance/state"}
SCALAR_TAGS = {"value": "value/V", "lambda_min": "estimator/lambda_min", "bellman_error": "bellman/delta",
               "J": "cost/J", "extrapolated_bellman_error": "bellman/extrapolated_mean_abs",
               "extrapolation_excitation": "bellman/extrapolation_lambda_min"}
HISTOGRAMS = (("Wc", "critic/Wc"), ("Wa", "actor/Wa"))  # sample key, tag: run 0's weights every histogram_every
STANDARD_KEYS = set(VECTOR_TAGS) | set(SCALAR_TAGS) | {"t", "xbar", "u_hat", "valid"}
# sample key -> the plant attribute naming its components
NAMED_BY = {"x": "state_names", "u": "input_names", "probe": "input_names", "theta_hat": "param_names",
            "theta_true": "param_names", "theta_error": "param_names", "measurement_noise": "state_names",
            "input_disturbance": "input_names", "state_disturbance": "state_names"}
LIST_LEAVES = 16   # a list of at most this many numbers becomes one hparam per entry (x0.0, ...), a longer one a text
# events the writer thread may hold: with SummaryWriter's default of 10 every put() waited on it, and a 20 s run's
# 2000 events took 0.38 s instead of 0.22 s (one chunk, medians of 3, 2 cores); they are written as they come all the
# same, and all of them by close()
MAX_QUEUE = 100_000
TEXT_LENGTH = 200  # characters of a list or a long string kept as an hparam's text
PNG_COLOURS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # PNG colour type -> channels, for the image summary's colorspace


class TensorBoardLogger:
    """A run's TensorBoard events in ``log_dir``: call it with each chunk of samples (a simulation callback).

    Parameters
    ----------
    log_dir : Path
        The event folder (``<run folder>/tb``).
    every : int, optional
        Log every ``every``-th sample (``output.tb_every``).
    histogram_every : int, optional
        Histograms of the weights every ``histogram_every``-th sample (``output.histogram_every``).
    plant : DriftFreePlant, optional
        Names the tags' components by its ``state_names``, ``input_names`` and ``param_names``; without it (or where
        a list is empty or of the wrong length) they go by index.
    """

    def __init__(self, log_dir: Path, every: int = 1, histogram_every: int = 100, plant: Any = None):
        from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415 - see the imports

        from aac_torch.outputs.crc32c import install  # noqa: PLC0415 - with TensorBoard's modules

        install()  # the records' checksums in NumPy, not TensorBoard's byte-by-byte Python: the same values
        self.log_dir = Path(log_dir)
        self.writer = SummaryWriter(log_dir=str(log_dir), max_queue=MAX_QUEUE)
        self.bins = np.asarray(self.writer.default_bins)  # as np.histogram makes the list, once
        self.every = max(1, every)
        self.histogram_every = max(1, histogram_every)
        self.count = 0
        self.step = 0  # of the last event written: the figures go there
        self.names = {key: tuple(getattr(plant, attribute, None) or ()) for key, attribute in NAMED_BY.items()}
        self.config: dict[str, Any] = {}
        self.closed = False

    def add_config(self, config: str | Mapping | DictConfig) -> None:
        """The composed config (its YAML text, or the config itself) as the text "config", kept for the HParams."""
        if isinstance(config, str):  # parsed as OmegaConf.create parses it, without making the DictConfig (3x slower)
            yaml_text, container = config, yaml.load(config, Loader=get_yaml_loader())
        else:
            node = config if isinstance(config, DictConfig) else OmegaConf.create(dict(config))
            yaml_text, container = OmegaConf.to_yaml(node, resolve=True), OmegaConf.to_container(node, resolve=True)
        self.config = config_hparams(container)
        self.writer.add_text("config", "```yaml\n" + yaml_text + "\n```", 0)

    def _columns(self, samples: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """tag -> (B, S) values, one column per scalar tag."""
        columns = {"state/xbar_norm": samples["xbar"].norm(dim=-1)}
        columns.update({tag: samples[key] for key, tag in SCALAR_TAGS.items() if key in samples})
        vectors = {key: (tag, samples[key]) for key, tag in VECTOR_TAGS.items() if key in samples}
        if "theta_hat" in samples and samples.get("theta_true") is not None \
                and samples["theta_hat"].shape == samples["theta_true"].shape:
            vectors["theta_error"] = ("estimator/theta_error", samples["theta_hat"] - samples["theta_true"])
        vectors.update({key: (f"plant/{key}", samples[key]) for key in samples if key not in STANDARD_KEYS})
        for key, (tag, values) in vectors.items():
            values = values.reshape(*values.shape[:2], -1)
            names = tag_names(self.names.get(key, ()), values.shape[2])
            columns.update({f"{tag}/{name}": values[..., i] for i, name in enumerate(names)})
        return columns

    def __call__(self, samples: dict[str, torch.Tensor]) -> None:
        from torch.utils.tensorboard.summary import histogram  # noqa: PLC0415 - imported by __init__ already

        columns = {tag: values.detach().cpu() for tag, values in self._columns(samples).items()}
        series = {tag: values[0] for tag, values in columns.items()}
        if next(iter(columns.values())).shape[0] > 1:
            series.update({f"{tag}/median": values.median(dim=0).values for tag, values in columns.items()})
        first, self.count = self.count, self.count + len(samples["t"])
        kept = [k for k in range(len(samples["t"])) if (first + k) % self.every == 0]
        if not kept:
            return
        steps = [round(t * 1000) for t in samples["t"][kept].tolist()]
        self.step = steps[-1]
        # one event per step carrying every scalar, all of a chunk encoded at once (scalar_records)
        framed = scalar_records(list(series), torch.stack(list(series.values()), dim=1)[kept].numpy(), steps,
                                time.time())
        for position in reversed([i for i, k in enumerate(kept) if (first + k) % self.histogram_every == 0]):
            k, step = kept[position], steps[position]
            framed.insert(position + 1, records([_event(histogram(tag, samples[key][0, k].detach().cpu(), self.bins),
                                                        step) for key, tag in HISTOGRAMS]))
        self.writer.flush()  # the events queued before (the config's text) are in the file first
        # the writer's own file, appended to while its thread waits on an empty queue (flushed just above)
        self.writer.file_writer.event_writer._general_file_writer.write(b"".join(framed))
        self.writer.flush()

    def hparam_values(self, overrides: Mapping[str, Any]) -> dict[str, bool | int | float | str]:
        """The HParams of the run: every setting of the config given to :meth:`add_config` (flattened keys), the
        config group choices Hydra made (``basis``, ``plant``, ``experiment``: :func:`group_choices`), and the
        overrides that neither holds (a library caller's own keys); the config's typed value wins over an
        override's text. Lists of overrides the config flattens already are left out."""
        values: dict[str, Any] = {}
        for key, value in overrides.items():
            key = str(key).lstrip("+~")
            if isinstance(value, (list, tuple, dict)) and any(name.startswith(key + ".") for name in self.config):
                continue  # x0=[1,2,3]: the config has x0.0, x0.1, x0.2
            values[key] = value if isinstance(value, (bool, int, float, str)) else _text(value)
        values.update(self.config)
        values.update(group_choices(self.log_dir.parent))
        return values

    def add_hparams(self, overrides: Mapping[str, Any], metrics: Mapping[str, Any]) -> None:
        """The run's settings (:meth:`hparam_values`) and its status as hyperparameters, and its final numeric
        metrics as metrics/<key> (the batch median of a per-run list) and summary/<key> (the batch summary:
        success_rate, final_state_error_median, ...), in this run's own event folder: TensorBoard opened at a folder
        of runs then compares them. (SummaryWriter.add_hparams would write them to a sub-run of their own.)"""
        from torch.utils.tensorboard.summary import hparams  # noqa: PLC0415 - see the imports

        values = self.hparam_values(overrides)
        values["status"] = str(metrics.get("status"))
        scalars = {f"metrics/{key}": value for key, value in
                   ((key, _final_number(value)) for key, value in metrics.items()) if value is not None}
        for key, value in (metrics.get("summary") or {}).items():  # the batch: success_rate, final_state_error_p90, ...
            for name, number in (value.items() if isinstance(value, dict) else [("", value)]):
                if _final_number(number) is not None:
                    scalars["summary/" + "_".join(filter(None, (key, name)))] = _final_number(number)
        step = self.step = round(float(metrics.get("t_final") or 0) * 1000)
        health = metrics.get("health")
        if health is not None:
            scalars["health/warnings"] = float(len(health[0])) if health else 0.0
            self.writer.add_text("health", health_text(health, metrics.get("health_notes") or []), step)
        for summary in hparams(values, scalars):
            self.writer.file_writer.add_summary(summary, step)
        for tag, value in scalars.items():
            self.writer.add_scalar(tag, value, step)
        self.writer.flush()

    def add_figures(self, folder: Path, step: int | None = None) -> int:
        """Every ``*.png`` in ``folder`` (the run's figures/) as the image ``figures/<name>`` at ``step`` (by default
        the last step logged: t_final in ms), also after :meth:`close` (into a new event file of the same folder).
        A missing folder logs nothing. Returns the number of images logged."""
        return add_figure_images(self.log_dir, folder, self.step if step is None else step,
                                 None if self.closed else self.writer)

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
        self.closed = True


def add_figure_images(log_dir: Path, folder: Path, step: int, writer: Any = None) -> int:
    """Every ``*.png`` in ``folder`` as the image ``figures/<name>`` at ``step`` of the events in ``log_dir``: with
    ``writer`` (an open SummaryWriter of that folder), among its events, else in a new event file. A missing folder
    logs nothing. Returns the number of images logged."""
    from tensorboard.compat.proto.summary_pb2 import Summary  # noqa: PLC0415 - see the imports
    from torch.utils.tensorboard import SummaryWriter  # noqa: PLC0415

    paths = sorted(Path(folder).glob("*.png")) if Path(folder).is_dir() else []
    images = [(path.stem, image) for path in paths if (image := _png_image(path.read_bytes())) is not None]
    if not images:
        return 0
    own = writer is None
    writer = SummaryWriter(log_dir=str(log_dir)) if own else writer
    values = [Summary.Value(tag=f"figures/{name}", image=image) for name, image in images]
    writer.file_writer.add_summary(Summary(value=values), step)
    writer.flush()
    if own:
        writer.close()
    return len(images)


def scalar_records(tags: Sequence[str], values: np.ndarray, steps: Sequence[int], wall_time: float) -> list[bytes]:
    """The serialized ``Event`` of each row of ``values`` (S, T), ``Event(wall_time, step, Summary(value=[Value(tag,
    simple_value), ...]))``, byte for byte what protobuf gives, framed as a TFRecord as :func:`records` frames it,
    without making S x T messages. The records of steps whose varints are equally long are one byte matrix: the same
    bytes in every row but for the step and each value's four bytes (fields in number order, a float field always
    written since simple_value is one of a oneof; step 0 left out, as proto3 leaves a default); their checksums
    are computed from those bytes alone (crc32c_rows)."""
    from aac_torch.outputs.crc32c import masked_crc32c, masked_crc32c_rows  # noqa: PLC0415 - with TensorBoard's

    template, slots = bytearray(), []
    for tag in tags:
        name = tag.encode()
        value = b"\x0a" + _varint(len(name)) + name + b"\x15"  # Value.tag (1), then Value.simple_value (2): float32
        template += b"\x0a" + _varint(len(value) + 4) + value  # Summary.value (1)
        slots.append(len(template))
        template += bytes(4)
    with np.errstate(over="ignore"):  # a float64 beyond float32's range is inf, as protobuf makes it
        floats = np.ascontiguousarray(values, dtype="<f4").view(np.uint8).reshape(len(steps), -1)
    head = b"\x09" + struct.pack("<d", wall_time)  # Event.wall_time (1)
    summary = b"\x2a" + _varint(len(template)) + bytes(template)  # Event.summary (5)
    columns = (np.array(slots, dtype=np.int64)[:, None] + np.arange(4)).ravel()
    steps = np.asarray(steps, dtype=np.int64)
    sizes = (steps > 0) * (1 + sum((steps >> (7 * k)) > 0 for k in range(1, 10)))  # the step's varint bytes
    framed: list[bytes] = [b""] * len(steps)
    for size in np.unique(sizes).tolist():
        rows = np.flatnonzero(sizes == size)
        length = len(head) + (1 + size if size else 0) + len(summary)
        header = struct.pack("<Q", length)
        record = np.zeros((len(rows), 12 + length + 4), dtype=np.uint8)  # length, its CRC, event, the event's CRC
        record[:, :12] = np.frombuffer(header + struct.pack("<I", masked_crc32c(header)), dtype=np.uint8)
        record[:, 12:12 + len(head)] = np.frombuffer(head, dtype=np.uint8)
        at = 12 + len(head)
        if size:  # Event.step (2): base-128, low group first, the high bit on all but the last byte
            record[:, at] = 0x10
            for k in range(size):
                record[:, at + 1 + k] = (steps[rows] >> (7 * k)) & 0x7F | (0x80 if k < size - 1 else 0)
            at += 1 + size
        record[:, at:at + len(summary)] = np.frombuffer(summary, dtype=np.uint8)
        floats_at = at + len(summary) - len(template) + columns
        record[:, floats_at] = floats[rows]
        varying = np.r_[np.arange(len(head) + 1, len(head) + 1 + size), floats_at - 12]  # in the event's bytes
        record[:, -4:] = masked_crc32c_rows(record[:, 12:-4], varying).astype("<u4").view(np.uint8).reshape(-1, 4)
        data = record.tobytes()
        width = record.shape[1]
        for position, row in enumerate(rows.tolist()):
            framed[row] = data[position * width:(position + 1) * width]
    return framed


def records(events: Sequence[bytes]) -> bytes:
    """The events as TFRecords, as TensorBoard's RecordWriter frames each: its length (uint64), the masked CRC-32C
    of the length, the bytes, their masked CRC-32C."""
    from aac_torch.outputs.crc32c import masked_crc32c  # noqa: PLC0415 - with TensorBoard's

    framed = []
    for event in events:
        header = struct.pack("<Q", len(event))
        framed.append(header + struct.pack("<I", masked_crc32c(header)) + event
                      + struct.pack("<I", masked_crc32c(event)))
    return b"".join(framed)


def _event(summary: Summary, step: int) -> bytes:
    from tensorboard.compat.proto.event_pb2 import Event  # noqa: PLC0415 - see the imports

    return Event(wall_time=time.time(), step=step, summary=summary).SerializeToString()


def _varint(number: int) -> bytes:
    """Protobuf's base-128 varint of a non-negative integer."""
    out = bytearray()
    while number > 0x7F:
        out.append(number & 0x7F | 0x80)
        number >>= 7
    out.append(number)
    return bytes(out)


def tag_names(names: Sequence[str], count: int) -> list[str]:
    """Tag-safe names of ``count`` components from a plant's mathtext names: ``\\psi`` -> ``psi``, ``x_1`` stays,
    ``\\bar{x}_1`` -> ``barx_1``; a name repeated gets its index appended. The indices ``0..count-1`` where
    ``names`` is not ``count`` long or a name has no letter or digit left."""
    plain = [re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_.\-]", "_", re.sub(r"[\\{}$\s]", "", str(name)))).strip("_")
             for name in names]
    if len(plain) != count or not all(plain):
        return [str(i) for i in range(count)]
    return [f"{name}_{i}" if plain.count(name) > 1 else name for i, name in enumerate(plain)]


def config_hparams(config: Any, prefix: str = "") -> dict[str, bool | int | float | str]:
    """Every setting of a config container as key -> value, keys flattened with dots (``critic.gamma_c``,
    ``plant._target_``): numbers, bools and strings as they are, a list of at most LIST_LEAVES numbers as one key per
    entry (``x0.0``, ``theta_range.1.0``), any other list as its compact JSON text; nulls are left out (no column
    value rather than a text among numbers)."""
    if isinstance(config, Mapping):
        flat: dict[str, Any] = {}
        for key, value in config.items():
            flat.update(config_hparams(value, f"{prefix}.{key}" if prefix else str(key)))
        return flat
    if isinstance(config, (list, tuple)):
        leaves = _leaves(config)
        if leaves is not None and len(leaves) <= LIST_LEAVES:
            return {f"{prefix}.{index}": value for index, value in leaves}
        return {prefix: _text(config)}
    if config is None:
        return {}
    if isinstance(config, (bool, int, float)):
        return {prefix: config}
    return {prefix: str(config)[:TEXT_LENGTH]}


def _leaves(items: Sequence, prefix: str = "") -> list[tuple[str, float]] | None:
    """(index path, number) of every entry of a (nested) list of numbers; None where one is not a number."""
    leaves: list[tuple[str, float]] = []
    for i, item in enumerate(items):
        index = f"{prefix}.{i}" if prefix else str(i)
        if isinstance(item, (list, tuple)):
            inner = _leaves(item, index)
            if inner is None:
                return None
            leaves += inner
        elif isinstance(item, (int, float)) and not isinstance(item, bool):
            leaves.append((index, item))
        else:
            return None
    return leaves


def _text(value: Any) -> str:
    try:
        text = json.dumps(value, separators=(", ", ": "), default=str)
    except (TypeError, ValueError):
        text = str(value)
    return text if len(text) <= TEXT_LENGTH else text[:TEXT_LENGTH - 3] + "..."


def group_choices(run_folder: Path) -> dict[str, str]:
    """The config group options picked for the run (``basis``: ``rbf``, ``experiment``: ``wmr_paper``; Hydra's own
    groups and unset ones left out): Hydra's, while a job of ``aac-run`` runs, else those recorded in the run
    folder's ``.hydra/hydra.yaml`` (a resumed run), else none (a library run)."""
    choices: Any = None
    try:
        from hydra.core.hydra_config import HydraConfig  # noqa: PLC0415 - Hydra only where aac-run uses it

        if HydraConfig.initialized():
            choices = OmegaConf.to_container(HydraConfig.get().runtime.choices)
    except (ImportError, ValueError):
        choices = None
    recorded = run_folder / ".hydra" / "hydra.yaml"
    if choices is None and recorded.is_file():
        try:
            choices = OmegaConf.to_container(OmegaConf.load(recorded).hydra.runtime.choices)
        except Exception:  # noqa: BLE001 - a damaged record: the HParams go without the choices
            choices = None
    return {str(key): str(value) for key, value in (choices or {}).items()
            if value is not None and not str(key).startswith(("hydra/", "schema/"))}


def _png_image(data: bytes) -> Summary.Image | None:
    """The PNG as an image summary, its width, height and channels from its IHDR chunk; None if it is not a PNG."""
    from tensorboard.compat.proto.summary_pb2 import Summary  # noqa: PLC0415 - see the imports

    if len(data) < 26 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", data[16:24])
    return Summary.Image(height=height, width=width, colorspace=PNG_COLOURS.get(data[25], 4),
                         encoded_image_string=data)


def health_text(health: list[list[str]], notes: list[str]) -> str:
    """The health warnings as Markdown: the notes, then a line per run with warnings (the first HEALTH_RUNS)."""
    lines = [f"- note: {note}" for note in notes]
    flagged = [(run, warnings) for run, warnings in enumerate(health) if warnings]
    for run, warnings in flagged[:HEALTH_RUNS]:
        lines += [f"- run {run}: {warning}" for warning in warnings]
    if len(flagged) > HEALTH_RUNS:
        lines.append(f"- ... and {len(flagged) - HEALTH_RUNS} more runs with warnings")
    return "\n".join(lines) if lines else f"no warnings ({len(health)} runs)"


HEALTH_RUNS = 20  # the runs listed in the health text; metrics.json has every one


def _final_number(value: Any) -> float | None:
    """A number, or the median of a per-run list of numbers (NaN when no run has one); None for anything else."""
    def number(item: Any) -> bool:
        return isinstance(item, (int, float)) and not isinstance(item, bool)

    if number(value):
        return float(value)
    if isinstance(value, (list, tuple)) and value and all(number(item) or item is None for item in value):
        finite = [float(item) for item in value if item is not None and math.isfinite(item)]
        return statistics.median(finite) if finite else math.nan
    return None
