"""Chaos: a service restores from a corrupt checkpoint in the middle of a real scan (issue 20).

In the middle of view k the service is SIGKILLed and, before the launcher restarts it, the file it
restores from is damaged on disk (cut in half, its tail overwritten with garbage): fusion's
``fusion.ckpt``, capture's ``capture.json``, the recorder's ``recompositions.jsonl``. The restarted
service must start with a clear warning, fall back to what is still sound (the checkpoint's
mirror copy; the recording's copy of the recompositions) and the scan must still end as
an undisturbed one does.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from chaos_harness import (
    FAULT_AT_VIEW,
    MAX_VIEWS,
    ROBOT,
    Scene,
    assert_scan_completed,
    counted,
    kill,
    mid_view,
    recovered,
    run_scan,
)

FILES = {
    "fusion": ("fusion.ckpt", "restoring its mirror copy",
               "fusion restores the checkpoint's mirror copy with a warning; the planner resends the goal of the "
               "view in progress, capture resends its frames"),
    "capture": ("capture.json", "resuming from its mirror copy",
                "capture sets the checkpoint aside (.bad) and resumes from its mirror copy with a warning; the "
                "planner resends the unanswered goal"),
    "recorder": ("recompositions.jsonl", "had unreadable lines: rebuilt",
                 "the recorder rebuilds recompositions.jsonl from the recording's copy with a warning"),
}


def damage(path: Path) -> None:
    """Cut ``path`` in half and overwrite what is left of its tail with garbage."""
    payload = path.read_bytes()
    half = payload[: len(payload) // 2]
    path.write_bytes(half[: max(0, len(half) - 16)] + b"\xc1\x00garbage\xff\xfe\n" + b"\x00" * 4)


def corrupt(service: str):
    """A ``while_down``: damage the file ``service`` restores from."""
    name = FILES[service][0]

    def while_down(scene: Scene) -> None:
        if service == "recorder":
            path = scene.out / name
        else:
            path = scene.out / "state" / ROBOT / scene.scan / name
        assert path.exists(), path
        damage(path)

    return while_down


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("service", sorted(FILES))
def test_a_corrupt_checkpoint_restored_mid_scan(tiny_catalog, tmp_path, baselines, fault_table, service):
    name, warning, recovered_by = FILES[service]
    fault = kill(f"corrupt {name}, {service} killed mid-view", service, mid_view(FAULT_AT_VIEW), corrupt(service))
    result = run_scan(tiny_catalog, tmp_path / "corrupt", fault)
    assert_scan_completed(result)
    assert result.report["restarts"] == {service: 1}
    log = (result.out / "logs" / f"{service}.log").read_text()
    assert warning in log, log[-3000:]
    assert recovered(result.report, service, "checkpoint_fallbacks") == 1, result.report["recovered"]
    baselines.assert_within_spread(result)
    if service == "recorder":
        assert [line["iteration"] for line in result.report["progress"]] == list(range(MAX_VIEWS))
    fault_table.add(f"corrupt-{service}", fault.name, f"{recovered_by} ({counted(result.report)})", result,
                    baselines)
