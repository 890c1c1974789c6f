"""Progress (common/progress.py): the shared bar layout, and a training run's lines on stderr, stdout and in its log."""

from __future__ import annotations

import pytest
from rich.progress import BarColumn, TextColumn, TimeRemainingColumn

from common.progress import progress_columns


def test_columns_are_label_bar_counts_times_then_the_field():
    plain = progress_columns("dataset pose (train)")
    assert len(plain) == 5 and isinstance(plain[1], BarColumn) and isinstance(plain[-1], TimeRemainingColumn)
    assert plain[0].text_format == "dataset pose (train)"
    with_field = progress_columns("train rgcn", "status")
    assert len(with_field) == 6 and isinstance(with_field[-1], TextColumn)
    assert with_field[-1].text_format == "{task.fields[status]}"


def test_training_progress_prints_lines_on_stderr_results_on_stdout_and_logs_both(tmp_path, capsys):
    from common.progress import TrainingProgress

    log = tmp_path / "run" / "train.log"
    with TrainingProgress("train rgcn", log, lambda figures: f"loss {figures['loss']:.2f}") as progress:
        progress.status("rgcn run: from scratch")
        progress.step(1, 2, {"loss": 0.5})
        progress.evaluation(2, 2, {"loss": 0.25, "held_out_pa": 0.8125})
        progress.result("weights rgcn.pt: 2 steps")
    captured = capsys.readouterr()
    assert captured.err.splitlines() == ["rgcn run: from scratch", "step 2/2 loss 0.25 held_out_pa 0.8125"]
    assert captured.out == "weights rgcn.pt: 2 steps\n"
    logged = [line.split(" ", 2)[2] for line in log.read_text().splitlines()]  # after the date and the time
    assert logged == ["rgcn run: from scratch", "step 2/2 loss 0.25 held_out_pa 0.8125", "weights rgcn.pt: 2 steps"]
    with pytest.raises(KeyboardInterrupt), TrainingProgress("train rgcn", log, str):
        raise KeyboardInterrupt
    assert log.read_text().splitlines()[-1].endswith("stopped: KeyboardInterrupt: ")
