"""Chaos: a hung process and a lost router during a real distributed scan (issue 20).

A hung process is SIGSTOPped for 30 s and then SIGCONTed (its peers' calls and messages go
unanswered; past Zenoh's lease its sessions and liveliness tokens drop, and what was published to
it meanwhile is lost): fusion in the middle of a view, the perception worker as the planner's
expert calls reach it. The router is closed
and opened again on its endpoint (every message published meanwhile is lost, every client
reconnects by itself) after a goal, in the middle of a view, and at the scan's end (as its last
view ends: that view's segmentation calls lose their worker, the last recomposition and the
ScanDone may be lost). Each scan must end normally with its objects
within the undisturbed spread.
"""

from __future__ import annotations

import pytest
from chaos_harness import (
    FAULT_AT_VIEW,
    LAST_VIEW,
    assert_scan_completed,
    counted,
    mid_view,
    on,
    pause,
    restart_router,
    run_scan,
)

PAUSES = {
    "fusion": (lambda: pause("SIGSTOP fusion 30 s mid-view", "fusion", mid_view(FAULT_AT_VIEW)),
               "SIGCONT: fusion, whose loop stood still, announces its latest state; the planner resends the "
               "view's goal, capture resends its frames"),
    "perception": (lambda: pause("SIGSTOP the perception worker 30 s in the planner's call", "perception",
                                 on("view", FAULT_AT_VIEW)),
                   "the planner's call fails; once the worker's liveliness drops the planner holds its step "
                   "until the resumed worker is back"),
}
ROUTER = {
    "after-goal": (on("goal", FAULT_AT_VIEW), "the goal's answers lost: the planner resends the unanswered goal, "
                                              "capture resends the view"),
    "mid-view": (mid_view(FAULT_AT_VIEW), "the view's frames lost: the planner resends its goal (or fusion "
                                          "refuses the view once), capture resends the frames; fusion skips "
                                          "the copies of those that came"),
    "scan-end": (on("view", LAST_VIEW), "down as the last view ends: a segmentation call that lost its worker "
                                        "waits for it and is made again; a lost ScanDone is asked for by the "
                                        "recorder and the runner"),
}


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("service", sorted(PAUSES))
def test_a_hung_process_for_30_s(tiny_catalog, tmp_path, baselines, fault_table, service):
    build, recovered_by = PAUSES[service]
    fault = build()
    result = run_scan(tiny_catalog, tmp_path / "paused", fault)
    assert_scan_completed(result)
    assert result.report["restarts"] == {}  # 30 s is not long enough to look dead (Health timeout 180 s)
    baselines.assert_within_spread(result)
    fault_table.add(f"sigstop-{service}", fault.name, f"{recovered_by} ({counted(result.report)})", result,
                    baselines)


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("when", sorted(ROUTER))
def test_the_router_restarted_mid_scan(tiny_catalog, tmp_path, baselines, fault_table, when):
    trigger, recovered_by = ROUTER[when]
    fault = restart_router(f"router restarted ({when})", trigger)
    result = run_scan(tiny_catalog, tmp_path / "restarted", fault)
    assert_scan_completed(result)
    assert result.report["restarts"] == {}
    baselines.assert_within_spread(result)
    fault_table.add(f"router-{when}", fault.name, f"{recovered_by} ({counted(result.report)})", result, baselines,
                    router_down_s=round(fault.detail, 2))
