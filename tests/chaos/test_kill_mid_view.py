"""Chaos: each service SIGKILLed in the middle of a view of a real distributed scan (issue 20).

Once NavGoal k has gone out and the first frame of view k has come, one service is SIGKILLed
before its ViewDone k (chaos_harness.mid_view). The launcher restarts it; the scan must still end
normally, with the restart counted in the report and its objects within the spread of the
undisturbed scans of the same room.
"""

from __future__ import annotations

import pytest
from chaos_harness import FAULT_AT_VIEW, assert_scan_completed, counted, kill, mid_view, run_scan

RECOVERY = {
    "fusion": "launcher restart; fusion restores its checkpoint and announces it, the planner resends the "
              "view's goal, capture resends the view's frames",
    "capture": "launcher restart; capture resumes from its checkpoint, the planner resends the unanswered goal "
               "and capture takes the view again in place",
    "recorder": "launcher restart; the recorder keeps recompositions.jsonl and records the next MCAP segment",
    "segmentation": "launcher restart; fusion's call, its worker gone, made again on the restarted worker once it "
                    "is back (or, none back within wait_for_workers_s, the frame integrated without objects, counted)",
    "perception": "launcher restart; the planner's expert calls go to the restarted worker",
    "retrieval": "launcher restart; the planner's expert calls go to the restarted worker",
    "planner": "launcher restart; the planner resumes from fusion's latest state",
}


def kill_mid_view(catalog, tmp_path, baselines, fault_table, service: str, label: str | None = None, *,
                  subset: bool = False) -> None:
    """``label``: the launcher's name of the process (an expert worker's carries its instance);
    ``subset``: only that every object found is one an undisturbed scan found."""
    fault = kill(f"SIGKILL {service} mid-view", service, mid_view(FAULT_AT_VIEW))
    result = run_scan(catalog, tmp_path / "killed", fault)
    assert_scan_completed(result)
    assert result.report["restarts"] == {label or service: 1}
    baselines.assert_within_spread(result, subset=subset)
    fault_table.add(f"kill-{service}", fault.name, f"{RECOVERY[service]} ({counted(result.report)})", result,
                    baselines, restart_s=round(fault.detail, 2))


@pytest.mark.slow
@pytest.mark.ci  # CI's representative chaos case: three undisturbed scans and one killed, ~2 min on 2 busy cores
@pytest.mark.timeout(900)
def test_fusion_killed_mid_view(tiny_catalog, tmp_path, baselines, fault_table):
    """The issue's stall: the restarted fusion announces its restored state, the planner sends the
    view's goal again at once and capture sends the same frames again, so the scan is unchanged."""
    kill_mid_view(tiny_catalog, tmp_path, baselines, fault_table, "fusion")


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("service", ["segmentation", "perception", "retrieval"])
def test_an_expert_worker_killed_mid_view(tiny_catalog, tmp_path, baselines, fault_table, service):
    """Stateless: restarted, the pool finds it again (or the callers' calls go to it once back)."""
    kill_mid_view(tiny_catalog, tmp_path, baselines, fault_table, service, f"{service}-w0")


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("service", ["capture", "recorder"])
def test_a_robot_service_killed_mid_view(tiny_catalog, tmp_path, baselines, fault_table, service):
    kill_mid_view(tiny_catalog, tmp_path, baselines, fault_table, service)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_planner_killed_mid_view(tiny_catalog, tmp_path, baselines, fault_table):
    """The restarted planner resumes from fusion's latest state and the scan ends normally. Its
    loop's history (the points and look-arounds earlier goals covered, failed targets) and the
    recomposer's caches are not checkpointed, so the next-best views after the restart may differ
    (seed 5: one view, and the desk it found, differed): only what it finds is checked against the
    undisturbed scans, not that it finds everything."""
    kill_mid_view(tiny_catalog, tmp_path, baselines, fault_table, "planner", subset=True)
