"""Progress of the long jobs (dataset builds, training runs): one column layout, one stream.

Every bar shows a label, the bar, done/total, the elapsed and the remaining time, and, where the
job reports more, one of its task's fields (figures, a status line). A training run's progress
(:class:`TrainingProgress`) goes to stderr: the bar with its latest figures, and above it a line
per status and per held-out evaluation, which its log file records too.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import TextIO

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from common.training_runs import TrainingReporter


def progress_columns(label: str, field: str | None = None) -> tuple[ProgressColumn, ...]:
    """The columns of a ``rich.progress.Progress``: ``label`` (rich markup, may name ``{task.description}``),
    bar, done/total, elapsed, remaining, then the task field ``field`` when given."""
    columns: tuple[ProgressColumn, ...] = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                           TimeRemainingColumn())
    return (*columns, TextColumn(f"{{task.fields[{field}]}}")) if field else columns


def figures_line(step: int, total: int, figures: dict[str, float]) -> str:
    """``step 150/2000 loss 0.4321 held_out_pa 0.8125 ...``: every figure, four significant digits."""
    return f"step {step}/{total} " + " ".join(f"{name} {value:.4g}" for name, value in figures.items())


class TrainingProgress(TrainingReporter):
    """A training run's progress on stderr, its lines also appended to ``log_path``.

    The bar shows ``summarise(figures)`` after every step (``show_bar=False``, or stderr not being
    a terminal, leaves only the lines); :meth:`status`, :meth:`evaluation` and :meth:`line` print
    a line above it and log it with the time of day; :meth:`result` prints a closing line on
    stdout and logs it. Use as a context manager.
    """

    def __init__(self, label: str, log_path: Path, summarise: Callable[[dict[str, float]], str],
                 show_bar: bool = True):
        self.label, self.summarise, self.log_path = label, summarise, Path(log_path)
        self.console = Console(stderr=True)
        self.bar = Progress(*progress_columns("{task.description}", "figures"), console=self.console,
                            disable=not (show_bar and self.console.is_terminal), redirect_stdout=False)
        self.train_task: TaskID | None = None
        self.data_task: TaskID | None = None
        self.log: TextIO | None = None

    def __enter__(self) -> TrainingProgress:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log = self.log_path.open("a", encoding="utf-8")
        self.bar.start()
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        if error is not None:
            self.line(f"stopped: {kind.__name__}: {error}")
        self.bar.stop()
        self.log.close()

    def line(self, text: str) -> None:
        """Print ``text`` above the bar (stderr, not wrapped) and append it to the log."""
        self.console.print(text, markup=False, highlight=False, soft_wrap=True)
        self._log(text)

    def _log(self, text: str) -> None:
        self.log.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {text}\n")
        self.log.flush()

    def result(self, text: str) -> None:
        """A closing line (where the weights went, their figures): on stdout once the bar is gone, and in the log."""
        self.bar.stop()
        print(text, flush=True)
        self._log(text)

    def status(self, message: str) -> None:
        self.line(message)

    def step(self, step: int, total: int, figures: dict[str, float]) -> None:
        if self.train_task is None:
            self.train_task = self.bar.add_task(self.label, total=total, figures="")
        self.bar.update(self.train_task, completed=step, total=total, figures=self.summarise(figures))

    def evaluation(self, step: int, total: int, figures: dict[str, float]) -> None:
        self.line(figures_line(step, total, figures))

    def data(self, done: int, total: int) -> None:
        """Data preparation (``done`` of ``total`` shards), on a bar of its own."""
        if self.data_task is None:
            self.data_task = self.bar.add_task("prepare data", total=total, figures="")
        self.bar.update(self.data_task, completed=done, total=total)
