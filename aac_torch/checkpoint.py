"""A simulation stopped between two windows of segments, with everything it needs to go on exactly.

:func:`~aac_torch.simulation.simulate` captures one at the start of every window when asked to (``on_checkpoint``):
it hands the due ones to ``on_checkpoint`` (``output.checkpoint_every``) and returns the last with an interrupted
run. Going on from it (``simulate(..., resume=checkpoint)``) gives the run that was never stopped: every part of the
loop that a step reads is in it.
"""

from __future__ import annotations

import os
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any

import torch

FORMAT = 2  # the layout of a checkpoint file; a file of another layout is refused (2: the per-run solver
# holds its state's light parts first)


def copies(owner: object, keys: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """Clones of ``owner``'s tensors ``keys``: a part of a checkpoint or a snapshot."""
    return {key: getattr(owner, key).clone() for key in keys}


def load_copies(owner: object, state: dict[str, torch.Tensor], keys: tuple[str, ...], what: str) -> None:
    """Set ``owner``'s tensors ``keys`` to clones of those in ``state``, in their dtype and device. Raises
    ValueError, naming ``what``, where a shape differs (a state of another batch or system)."""
    for key in keys:
        current = getattr(owner, key)
        if state[key].shape != current.shape:
            raise ValueError(f"{what}: {key} of shape {tuple(state[key].shape)} for {tuple(current.shape)}")
        setattr(owner, key, state[key].to(current).clone())


@dataclass
class Checkpoint:
    """The state of a simulation at time ``t``, a window's start.

    Attributes
    ----------
    t : float
        The time reached: every run's state, stack and samples are those of t.
    state : tuple of torch.Tensor
        The ODE state's parts (x, Wc, Wa, Gamma, theta_hat, J, hidden), (B, ...) each.
    stack : dict
        :meth:`HistoryStack.state_dict`.
    active : torch.Tensor
        (B,) the runs still integrated.
    nfe : int
        Right-hand-side evaluations so far.
    solver : dict
        The solver's ``snapshot()``: each run's time, step, last step's rows and counts.
    divergence : list of dict
        The runs frozen so far, when and why.
    store, buffer : dict
        The samples kept so far and those not yet evaluated.
    initial_error : torch.Tensor
        (B,) ||xbar(0)||, for ``limits.error_ratio``.
    window : dict
        The window's size and the running rate of stack changes (they set where the next windows fall).
    wall_time_s : float
        Wall time spent so far.
    rng : torch.Tensor
        The global generator's state (nothing in the loop draws from it; a user's probe might).
    held : tuple of torch.Tensor or None
        What a sampled-data controller holds (``closed_loop.Held``: the measured state and the applied control).
    config : str or None
        The run's composed config as YAML, where a run folder's saver wrote the checkpoint: what
        :func:`aac_torch.resume` builds from (a run refused the folder rewrote its ``.hydra/`` meanwhile).
    hparams : dict or None
        The run's overrides for TensorBoard's HParams, likewise.
    """

    t: float
    state: tuple
    stack: dict
    active: torch.Tensor
    nfe: int
    solver: dict
    divergence: list
    store: dict
    buffer: dict
    initial_error: torch.Tensor
    window: dict
    wall_time_s: float
    rng: torch.Tensor
    held: tuple | None = None
    config: str | None = None
    hparams: dict | None = None

    def save(self, path: str | Path) -> None:
        """Write it to ``path`` through a temporary file, so a stop while writing leaves the previous one whole."""
        path = Path(path)
        temporary = path.with_name(path.name + ".tmp")
        try:
            with open(temporary, "wb") as file:  # opened here: a folder gone is the OSError it is, not torch's
                torch.save({"format": FORMAT, **{field.name: getattr(self, field.name) for field in fields(self)}},
                           file)  # RuntimeError "Parent directory ... does not exist"
            os.replace(temporary, path)
        finally:
            temporary.unlink(missing_ok=True)

    @classmethod
    def load(cls, path: str | Path) -> Checkpoint:
        """A checkpoint file written by :meth:`save`.

        Raises
        ------
        FileNotFoundError, ValueError
            Where ``path`` is missing or not a checkpoint of this layout.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no checkpoint")
        try:
            data: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as error:  # noqa: BLE001 - whatever torch.load raises on a file that is not one
            raise ValueError(f"{path}: not a checkpoint ({type(error).__name__})") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{path}: not a checkpoint of format {FORMAT}")
        missing = [field.name for field in fields(cls) if field.name not in data and field.default is MISSING
                   and field.default_factory is MISSING]
        if missing:  # a file of the format that lacks parts (cut short, or written by something else)
            raise ValueError(f"{path}: a checkpoint without {', '.join(missing)}")
        return cls(**{field.name: data[field.name] for field in fields(cls) if field.name in data})
