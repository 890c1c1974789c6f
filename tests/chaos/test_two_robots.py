"""Load and scale (issue 20, item 7): two robots, each scanning its own room, at once on one router
and one pool of each expert (``services.app.scan.run_fleet``). Each robot's result must be its solo
scan's: the room every chaos case scans against the three undisturbed scans' spread, the second
room against a solo scan of it. Nothing of one robot's traffic may reach the other's scan."""

from __future__ import annotations

from pathlib import Path

import pytest
from chaos_harness import MAX_VIEWS, SEED, ScanResult, assert_scan_completed, match_objects

from services.app.scan import DemoConfig, run_demo, run_fleet

OTHER_ROOM = 1_000_005
"""The second robot's room (a training room: this suite tunes nothing)."""


def _config(out: Path, catalog, seed: int, robot: str = "robot0") -> DemoConfig:
    return DemoConfig(out=out, robot=robot, seed=seed, max_views=MAX_VIEWS, renderer="raycast",
                      catalog=catalog.root, timeout_s=900)


def _result(report: dict, out: Path) -> ScanResult:
    return ScanResult(report, out)


@pytest.mark.slow
@pytest.mark.timeout(2400)
def test_two_robots_at_once_each_find_what_they_find_alone(tiny_catalog, baselines, tmp_path):
    solo = _result(run_demo(_config(tmp_path / "solo", tiny_catalog, OTHER_ROOM)), tmp_path / "solo")
    configs = [_config(tmp_path / "robot0", tiny_catalog, SEED),
               _config(tmp_path / "robot1", tiny_catalog, OTHER_ROOM, robot="robot1")]
    first, second = (_result(report, config.out) for report, config in zip(run_fleet(configs), configs, strict=True))
    for result, robot in ((first, "robot0"), (second, "robot1")):
        assert_scan_completed(result)
        assert result.report["robot"] == robot
    assert first.report["scan"] != second.report["scan"]
    assert first.report["n_gt"] == baselines.scans[0].report["n_gt"] and second.report["n_gt"] == solo.report["n_gt"]
    baselines.assert_within_spread(first)
    assert second.report["views"] == solo.report["views"]
    problems = match_objects(second.objects, solo.objects)
    assert not problems, "; ".join(problems)
    print(f"two robots: wall {first.report['wall_s']:.0f} s for both, solo {solo.report['wall_s']:.0f} s "
          f"(room {OTHER_ROOM}) and {baselines.wall_s:.0f} s (room {SEED}, median)")
