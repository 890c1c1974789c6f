"""A training run's directory, and what every network's training tells while it runs (``recompose train``).

A run of ``recompose train pose|rgcn|retrieval`` keeps everything in one directory: the settings
it ran with (``config.json``), its log (``train.log``: status lines, the figures of every held-out
evaluation and the summary), its resumable checkpoint (``checkpoint.pt``), and at the end the
weights and their model card, named as the package ships them. A later run in the same
directory resumes from the checkpoint unless it starts over, which discards all of these.
Installing copies the weights and the card over the shipped ones, each file atomically.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

CONFIG_FILE = "config.json"
LOG_FILE = "train.log"
CHECKPOINT_FILE = "checkpoint.pt"


class CheckpointMismatch(ValueError):
    """The run directory's checkpoint is of another network, loss, config or catalog."""


class TrainingReporter:
    """What a training loop tells while it runs; this one tells nobody (subclasses show or log it)."""

    def status(self, message: str) -> None:
        """A line about what the run is doing (loading, resuming, final figures)."""

    def step(self, step: int, total: int, figures: dict[str, float]) -> None:
        """After every step: its losses and the latest held-out figures (``held_out_`` names)."""

    def evaluation(self, step: int, total: int, figures: dict[str, float]) -> None:
        """After each held-out evaluation: the step's losses and the fresh held-out figures."""


def write_config(run_dir: Path, settings: dict[str, Any]) -> Path:
    """Write ``settings`` (paths as strings) to ``run_dir/config.json``; returns its path."""
    path = Path(run_dir) / CONFIG_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(settings, indent=2, default=str) + "\n")
    return path


def discard_run(run_dir: Path, outputs: Iterable[str]) -> list[Path]:
    """Remove what an earlier run left in ``run_dir`` (config, log, checkpoint and ``outputs``); returns what went.

    Only these files go: a run directory may be one the user keeps other things in.
    """
    removed = []
    for name in (CONFIG_FILE, LOG_FILE, CHECKPOINT_FILE, *outputs):
        path = Path(run_dir) / name
        if path.is_file():
            path.unlink()
            removed.append(path)
    return removed


def write_atomically(target: Path, write: Callable[[Path], None]) -> Path:
    """``write(path)`` a temporary file beside ``target``, then rename it to ``target``; returns ``target``.

    A reader of the target (a service loading its weights) sees the old file or the new one, never
    half of one; the file is readable by anyone, as shipped files are.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".partial")
    os.close(handle)
    try:
        write(Path(temporary))
        os.chmod(temporary, 0o644)  # mkstemp makes it private
        os.replace(temporary, target)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
    return target


def install(files: Iterable[Path], target_dir: Path) -> list[Path]:
    """Copy each file into ``target_dir`` under its name, each atomically (:func:`write_atomically`).

    Returns the installed paths.
    """
    return [write_atomically(Path(target_dir) / Path(source).name, lambda temporary, source=source:
                             shutil.copyfile(source, temporary)) for source in files]
