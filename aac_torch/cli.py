"""The Hydra app behind ``aac-run`` and ``python -m aac_torch``: compose -> build -> simulate -> write.

Exit codes of a single run: 0 ok, 2 a config error (one line on stderr naming the key), 3 diverged, 130 interrupted.
In a sweep (-m) a failing job is reported and the sweep goes on.
"""

from __future__ import annotations

import logging
import math
import signal
import statistics
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig
from tqdm import tqdm

from aac_torch.errors import ConfigError
from aac_torch.experiment import run

log = logging.getLogger("aac_torch")
CONFIG_DIR = str(Path(__file__).resolve().parent.parent / "conf")
EXIT_CODES = {"ok": 0, "diverged": 3, "interrupted": 130}


def _summary(metrics: dict, output_dir: Path) -> str:
    def fmt(values, digits=4):
        return ", ".join(f"{v:.{digits}g}" for v in values[:4]) + (", ..." if len(values) > 4 else "")

    parts = [f"status {metrics['status']}", f"t_final {metrics['t_final']:.4g} s",
             f"wall {metrics['wall_time_s']:.3g} s", f"nfe {metrics['nfe']}"]
    if "final_state_error" in metrics:
        parts += [f"final_state_error [{fmt(metrics['final_state_error'])}]",
                  f"theta_hat (run 0) [{fmt(metrics['theta_hat'][0], 6)}]",
                  f"cost [{fmt(metrics['cost'])}]"]
    if metrics.get("message"):
        parts.append(metrics["message"])
    return " | ".join(parts) + f"\noutputs: {output_dir}"


def _interrupt_on_sigterm() -> None:
    """SIGTERM (a scheduler's kill, a timeout) ends a run like Ctrl-C: cleanly, with its partial outputs."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def _progress_enabled(setting) -> bool:
    if isinstance(setting, str) and setting == "auto":
        return sys.stderr.isatty()
    return bool(setting)


@hydra.main(version_base=None, config_path=CONFIG_DIR, config_name="config")
def main(cfg: DictConfig) -> float:
    """Run one experiment. Returns the median cost J over the batch (the objective of a sweeper), NaN on failure."""
    hydra_config = HydraConfig.get()
    output_dir = Path(hydra_config.runtime.output_dir)
    in_sweep = hydra_config.mode == RunMode.MULTIRUN
    _interrupt_on_sigterm()
    progress = tqdm(total=float(cfg.t_final), unit="s", desc="simulated", leave=False,
                    disable=not _progress_enabled(cfg.output.progress),
                    bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}]")
    try:
        metrics, _ = run(cfg, output_dir, progress=progress)
    except ConfigError as error:
        progress.close()
        print(f"aac-run: config error: {error}", file=sys.stderr)
        if in_sweep:
            log.error("config error: %s", error)
            return math.nan
        sys.exit(2)
    progress.close()
    text = _summary(metrics, output_dir)
    log.info(text) if in_sweep else print(text)
    if metrics["status"] != "ok":
        if not in_sweep:
            sys.exit(EXIT_CODES[metrics["status"]])
        return math.nan
    return statistics.median(metrics["cost"])


if __name__ == "__main__":
    main()
