"""recompositions.jsonl across a recorder restart: damaged lines are rebuilt from the recording."""

from __future__ import annotations

import json

from common.codec import encode
from common.messages import Recomposition
from services.recorder.exports import iteration_json
from services.recorder.recording import McapRecording
from services.recorder.service import earlier_iterations, recorded_iterations


def _recomposition(iteration: int, scan: str = "s1") -> Recomposition:
    return Recomposition(iteration=iteration).stamped("r1", scan, iteration)


def test_damaged_lines_are_counted_and_the_recordings_copy_holds_every_iteration(tmp_path):
    lines = tmp_path / "recompositions.jsonl"
    recording = McapRecording(tmp_path / "recording.mcap")
    for iteration in range(3):
        recomposition = _recomposition(iteration)
        recording.write("recompose/r1/recomposition", recomposition, encode(recomposition))
    recording.write("recompose/r1/recomposition", _recomposition(7, "other"), encode(_recomposition(7, "other")))
    recording.flush()  # the recorder is killed here: the segment has no summary
    whole = [json.dumps(iteration_json(_recomposition(k))) for k in range(3)]
    lines.write_text(whole[0] + "\n" + whole[1][:20] + "\x00\x17garbage\n" + whole[2] + "\n")
    kept, unreadable = earlier_iterations(lines, "s1")
    assert [line["iteration"] for line in kept] == [0, 2] and unreadable == 1
    assert [line["iteration"] for line in recorded_iterations(tmp_path / "recording.mcap", "s1")] == [0, 1, 2]
    assert earlier_iterations(lines, "another scan") == ([], 0)
    recording.close()
