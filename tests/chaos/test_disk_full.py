"""Chaos: the disk fills under the recorder, and under fusion, in the middle of a real scan (issue 20).

The directory the service writes to is a small tmpfs of its own (root mounts it; the case is
skipped where mounting is not permitted). After NavGoal k the case fills it to the last byte and
frees it once view k's recomposition is out (the view was fused, recorded and recomposed on a full
disk), at least ``FULL_S`` later. Surviving means: the service keeps running (no restart), says so loudly
(an error logged, ``write_failures`` / ``checkpoint_failures`` counted) and writes what it could
not once space returns (``writes_recovered``), so no data is lost — every recomposition is in
recompositions.jsonl and the MCAP, fusion's checkpoint holds the last view — and the scan ends as
an undisturbed one does.
"""

from __future__ import annotations

import contextlib
import errno
import json
import subprocess
import time
from pathlib import Path

import pytest
from chaos_harness import (
    FAULT_AT_VIEW,
    MAX_VIEWS,
    Fault,
    Scene,
    assert_scan_completed,
    counted,
    on,
    recovered,
    run_scan,
)

from services.recorder.recording import recorded_messages

FULL_S = 2.0
"""The disk stays full this long at least, seconds (and until view k's recomposition is out)."""
SIZE = "48m"
"""The tmpfs: room for a scan's outputs (~6 MB) with margin."""


@contextlib.contextmanager
def small_disk(path: Path):
    """``path`` as a tmpfs of its own for the block; skip when it cannot be mounted."""
    path.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={SIZE}", "tmpfs", str(path)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root or CAP_SYS_ADMIN): {mounted.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def fill_for(disk: Path, seconds: float) -> Fault:
    """After goal k: fill ``disk`` to the last byte, keep it full ``seconds`` and until view k's
    recomposition is out, then free it. Its detail: the bytes written to fill it."""

    def fill(scene: Scene) -> int:
        filler, written = disk / "filler.bin", 0
        with open(filler, "wb", buffering=0) as stream:
            block = b"\0" * (1 << 20)
            while True:
                try:
                    written += stream.write(block)
                except OSError as exc:
                    if exc.errno != errno.ENOSPC:
                        raise
                    if len(block) == 1:
                        break
                    block = block[: len(block) // 16] or b"\0"
        time.sleep(seconds)
        scene.seen("recomposition", FAULT_AT_VIEW, 120.0)
        filler.unlink()
        return written

    return Fault("disk full", on("goal", FAULT_AT_VIEW), fill)


def recorded_iterations(out: Path) -> tuple[list[int], list[int]]:
    """The recomposition iterations in recompositions.jsonl and in the recording's segments."""
    from common.codec import decode
    from common.messages import Recomposition

    lines = [json.loads(line)["iteration"] for line in (out / "recompositions.jsonl").read_text().splitlines()]
    recorded = [decode(m.payload, Recomposition).iteration for m in recorded_messages(out / "recording.mcap")
                if m.type_name == "Recomposition"]
    return lines, recorded


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_disk_fills_under_the_recorder(tiny_catalog, tmp_path, baselines, fault_table):
    """The recorder's out_dir is the small disk; the logs, checkpoints and truth log live elsewhere."""
    out = tmp_path / "full"
    elsewhere = tmp_path / "elsewhere"
    with small_disk(out):
        for name in ("logs", "state"):
            (elsewhere / name).mkdir(parents=True, exist_ok=True)
            (out / name).symlink_to(elsewhere / name)
        fault = fill_for(out, FULL_S)
        fault.name = "disk full under the recorder (a view and its recomposition)"
        result = run_scan(tiny_catalog, out, fault,
                          services={"capture": {"sim": {"truth_log": str(elsewhere / "sim_truth.jsonl")}}})
        assert_scan_completed(result)
        assert result.report["restarts"] == {}
        baselines.assert_within_spread(result)
        assert recovered(result.report, "recorder", "write_failures") >= 1, result.report["recovered"]
        assert recovered(result.report, "recorder", "writes_recovered") >= 1, result.report["recovered"]
        lines, recorded = recorded_iterations(out)
        assert lines == list(range(MAX_VIEWS)), lines  # none lost while the disk was full
        assert sorted(set(recorded)) == list(range(MAX_VIEWS)), recorded
        fault_table.add("disk-recorder", fault.name, "the recorder keeps what it could not write and writes it once "
                        f"space returns ({counted(result.report)})", result, baselines,
                        filled_mb=round(fault.detail / 2**20, 1))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_disk_fills_under_fusion(tiny_catalog, tmp_path, baselines, fault_table):
    """Fusion's checkpoint_dir is the small disk: the views fused while it is full are published
    from memory (loudly), and the checkpoint is written again once space returns."""
    disk = tmp_path / "fusion-state"
    with small_disk(disk):
        fault = fill_for(disk, FULL_S)
        fault.name = "disk full under fusion (a view and its recomposition)"
        result = run_scan(tiny_catalog, tmp_path / "out", fault, services={"fusion": {"checkpoint_dir": str(disk)}})
        assert_scan_completed(result)
        assert result.report["restarts"] == {}
        baselines.assert_within_spread(result)
        assert recovered(result.report, "fusion", "checkpoint_failures") >= 1, result.report["recovered"]
        assert recovered(result.report, "fusion", "writes_recovered") >= 1, result.report["recovered"]
        from services.fusion.checkpoint import checkpoint_path, load_checkpoint

        path = checkpoint_path(str(disk), "robot0", result.report["scan"])
        state, unusable = load_checkpoint(path, "robot0", result.report["scan"])
        assert state is not None and not unusable
        log = (tmp_path / "out" / "logs" / "fusion.log").read_text()
        assert "checkpoint not written" in log and "checkpoint written again" in log
        fault_table.add("disk-fusion", fault.name, "fusion publishes from memory, logs and counts the failed "
                        f"checkpoint and writes it again once space returns ({counted(result.report)})", result,
                        baselines, filled_mb=round(fault.detail / 2**20, 1))
