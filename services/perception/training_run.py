"""What the pose network's and the RGCN's training runs share (paper §4.2, §4.3; ``recompose train``).

Both train with AdamW under a linear warm-up and a cosine decay to 5 % of the peak rate, clip
the gradient norm, and are seeded, resumable and budgeted: a run takes steps until its step count
or its time budget is spent (a resumed run counts its earlier time), measures held-out figures
every few steps, and writes an atomic checkpoint (a partial file, then a rename) every few
minutes holding the network, the optimiser, the step, the elapsed time and the history. A
checkpoint resumes only a run of the same network and loss; its step count and budget may change.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import torch

from common.training_runs import CheckpointMismatch, TrainingReporter


@dataclass
class OptimiserConfig:
    """AdamW, its learning-rate schedule and the gradient clip."""

    learning_rate: float = 1e-3
    """Peak AdamW learning rate (linear warm-up, then cosine decay to 5 %)."""
    warmup_steps: int = 100
    """Steps of linear warm-up."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    grad_clip: float = 1.0
    """Gradient-norm clip."""


class RunConfig(Protocol):
    """The settings of a training run that :meth:`ResumableRun.train` reads."""

    steps: int
    budget_s: float
    eval_every: int
    checkpoint_every_s: float


def warmup_cosine_rate(step: int, steps: int, config: OptimiserConfig, least_progress: float = 0.0) -> float:
    """The learning rate at ``step`` of ``steps``: warm-up, then cosine decay over the run's progress.

    The progress is the share of the steps after the warm-up, or ``least_progress`` (0 to 1) where
    that is larger.
    """
    if step < config.warmup_steps:
        return config.learning_rate * (step + 1) / config.warmup_steps
    progress = min(1.0, max((step - config.warmup_steps) / max(1, steps - config.warmup_steps), least_progress))
    return config.learning_rate * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))


def clipped_step(optimiser: torch.optim.Optimizer, loss: torch.Tensor, parameters: Iterable[torch.Tensor],
                 grad_clip: float) -> None:
    """One optimiser step on ``loss`` with the gradient norm clipped to ``grad_clip``."""
    optimiser.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(parameters, grad_clip)
    optimiser.step()


class ResumableRun:
    """A training run's state: network, optimiser, step, elapsed time and history, and its checkpoint.

    ``network_key`` names the network's state dict in the checkpoint; ``identity`` holds the
    checkpoint entries (network and loss settings) a resumed run must match.
    """

    def __init__(self, network: torch.nn.Module, config: OptimiserConfig, checkpoint_path: Path,
                 network_key: str, identity: dict[str, Any]):
        self.network = network
        self.optimiser = torch.optim.AdamW(network.parameters(), lr=config.learning_rate,
                                           weight_decay=config.weight_decay)
        self.checkpoint_path = checkpoint_path
        self.network_key, self.identity = network_key, identity
        self.step, self.elapsed_s = 0, 0.0
        self.history: list[dict[str, float]] = []

    def extra_state(self) -> dict[str, Any]:
        """Checkpoint entries a subclass adds (none here)."""
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`extra_state` saved (nothing here)."""

    def history_entry(self, figures: dict[str, float]) -> dict[str, float]:
        """The history's record of an evaluation: the figures, then the step and the elapsed time."""
        return {**figures, "step": self.step, "elapsed_s": self.elapsed_s}

    def save_checkpoint(self) -> None:
        """Write the checkpoint atomically (a partial file, then a rename)."""
        self.checkpoint_path.parent.mkdir(parents=True, exist_ok=True)
        partial = self.checkpoint_path.with_name(f".{self.checkpoint_path.name}.partial")
        torch.save({self.network_key: self.network.state_dict(), "optimiser": self.optimiser.state_dict(),
                    "step": self.step, "elapsed_s": self.elapsed_s, "history": self.history,
                    **self.identity, **self.extra_state()}, partial)
        partial.replace(self.checkpoint_path)

    def resume(self) -> bool:
        """Load the checkpoint if there is one (CheckpointMismatch unless of this network and loss); True if loaded."""
        if not self.checkpoint_path.is_file():
            return False
        state = torch.load(self.checkpoint_path, map_location="cpu", weights_only=True)
        if any(state[key] != value for key, value in self.identity.items()):
            raise CheckpointMismatch(f"{self.checkpoint_path} holds a run of another network or loss; "
                                     "start over (--fresh) or train in another run directory")
        self.network.load_state_dict(state[self.network_key])
        self.optimiser.load_state_dict(state["optimiser"])
        self.step, self.elapsed_s, self.history = state["step"], state["elapsed_s"], state["history"]
        self.load_extra_state(state)
        return True

    def train(self, config: RunConfig, learning_rate: Callable[[int, float], float],
              train_step: Callable[[], dict[str, float]], held_out: Callable[[], dict[str, float]],
              report: TrainingReporter | None = None, after_checkpoint: Callable[[], None] | None = None) -> None:
        """Take steps until ``config.steps`` or ``config.budget_s`` is spent, checkpointing as it goes.

        Before each step the rate is ``learning_rate(step, elapsed_s)``; ``train_step()`` takes the
        step and returns its figures. Every ``eval_every`` steps and at the last one, the
        ``held_out()`` figures join them (prefixed ``held_out_``), the history records them and
        ``report`` hears of the evaluation; it hears of every step.
        ``after_checkpoint()`` runs after each timed checkpoint; the final one is the caller's.
        """
        report = report or TrainingReporter()
        # a resumed run reports its latest held-out figures until the next evaluation (not their step)
        figures = {k: v for k, v in (self.history[-1] if self.history else {}).items() if k not in ("step", "elapsed_s")}
        last_checkpoint, started = time.monotonic(), time.monotonic() - self.elapsed_s
        while self.step < config.steps and self.elapsed_s < config.budget_s:
            for group in self.optimiser.param_groups:
                group["lr"] = learning_rate(self.step, self.elapsed_s)
            figures.update(train_step())
            self.step += 1
            self.elapsed_s = time.monotonic() - started
            if self.step % config.eval_every == 0 or self.step == config.steps:
                figures.update({f"held_out_{k}": v for k, v in held_out().items()})
                self.history.append(self.history_entry(figures))
                report.evaluation(self.step, config.steps, figures)
            report.step(self.step, config.steps, figures)
            if time.monotonic() - last_checkpoint >= config.checkpoint_every_s:
                self.save_checkpoint()
                last_checkpoint = time.monotonic()
                if after_checkpoint:
                    after_checkpoint()
