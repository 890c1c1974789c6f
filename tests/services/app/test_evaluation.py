"""``recompose eval``: seeds, the tables from per-scan reports, resuming, and the Table 3 replay."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.app.evaluation import (
    EvalConfig,
    accuracy_curves,
    aggregate,
    carried,
    curve_areas,
    evaluate,
    markdown_table,
    parse_seeds,
    scan_dir,
    summarise,
    write_markdown,
)


def test_seeds_parse_ranges_lists_and_mixes():
    assert parse_seeds("0-3") == [0, 1, 2, 3]
    assert parse_seeds("7,1,4") == [1, 4, 7]
    assert parse_seeds("0-2, 9,2") == [0, 1, 2, 9]
    for bad in ("", "a-b", "1,x", ","):
        with pytest.raises(ValueError, match="seed"):
            parse_seeds(bad)


def test_summary_is_mean_and_population_std_over_rooms_that_have_the_column():
    reports = [{"PA": 0.5, "DC": 10.0}, {"PA": 1.0, "DC": None}, {"PA": 0.0}]
    summary = summarise(reports, ("PA", "DC", "GE"))
    assert summary["rooms"] == 3
    assert summary["PA"] == pytest.approx({"mean": 0.5, "std": (1 / 6) ** 0.5, "n": 3})
    assert summary["DC"] == {"mean": 10.0, "std": 0.0, "n": 1}
    assert summary["GE"] is None


def _report(out, method, seed, **figures):
    directory = scan_dir(out, method, seed)
    directory.mkdir(parents=True)
    (directory / "report.json").write_text(json.dumps(figures))


def test_tables_come_from_the_reports_of_the_configured_seeds(tmp_path):
    _report(tmp_path, "ours", 0, PA=0.5, DC=10.0, NBV=4)
    _report(tmp_path, "ours", 1, PA=1.0, DC=20.0, NBV=6)
    _report(tmp_path, "ours", 2, PA=0.0, DC=99.0, NBV=9)  # not a configured seed
    _report(tmp_path, "coverage", 0, PA=0.25, DC=30.0)
    (scan_dir(tmp_path, "coverage", 1)).mkdir(parents=True)
    (scan_dir(tmp_path, "coverage", 1) / "failure.txt").write_text("Traceback ...")
    results = aggregate(EvalConfig(seeds=[0, 1], methods=["ours", "coverage"], out=tmp_path))

    ours = results["table2_online"]["ours"]
    assert ours["rooms"] == 2 and ours["PA"]["mean"] == 0.75 and ours["DC"]["mean"] == 15.0
    assert results["table2_online"]["coverage"]["rooms"] == 1
    assert results["table4_nbv_ablations"]["ours"]["NBV"]["mean"] == 5.0
    assert results["failures"] == ["scans/coverage/seed-1"]
    assert results["table3_recomposition_ablations"] == {}
    table = markdown_table("Table 2", results["table2_online"], ("DC", "PA", "GE"))
    assert "| ours | 2 | 15.0 ± 5.0 | 0.750 ± 0.250 | – |" in table
    assert "DC ↓" in table and "PA ↑" in table
    perfect = aggregate(EvalConfig(seeds=[0], methods=["ours"], out=tmp_path, odometry_model="perfect",
                                   localisation=False))
    assert (results["odometry"], results["localisation"]) == ("drift", True)
    assert (perfect["odometry"], perfect["localisation"]) == ("perfect", False)
    write_markdown(perfect, tmp_path / "results.md")
    assert "Masks learned, perfect odometry, localisation off, raycast renderer." in (tmp_path / "results.md").read_text()


def test_a_curve_carries_each_rooms_last_value_forward():
    rows = [{"views": 1, "DC": 0.0, "PA": 0.2}, {"views": 2, "DC": 1.5, "PA": 0.5}, {"views": 3, "DC": 2.0, "PA": 0.4}]
    np.testing.assert_allclose(carried(rows, "views", np.arange(1.0, 6.0)), [0.2, 0.5, 0.4, 0.4, 0.4])
    np.testing.assert_allclose(carried(rows, "DC", np.array([0.0, 1.0, 2.0, 3.0])), [0.2, 0.2, 0.4, 0.4])
    np.testing.assert_allclose(carried([{"views": 2, "PA": 0.5}], "views", np.arange(1.0, 4.0)), [0.0, 0.5, 0.5])


def test_curves_average_every_room_with_no_survivor_bias(tmp_path):
    """Room 0 stops after 2 views at PA 1.0, room 1 scans 4 views: at views 3 and 4 the mean keeps
    room 0's 1.0 (a mean of the rooms still scanning would show room 1's alone)."""
    _report(tmp_path, "ours", 0, PA=1.0, progress=[{"views": 1, "DC": 0.0, "PA": 0.5}, {"views": 2, "DC": 1.0, "PA": 1.0}])
    _report(tmp_path, "ours", 1, PA=0.2, progress=[{"views": k, "DC": float(k), "PA": 0.2} for k in range(1, 5)])
    config = EvalConfig(seeds=[0, 1], methods=["ours"], out=tmp_path, max_views=4)
    grid, values = accuracy_curves(config, "views")["ours"]
    np.testing.assert_allclose(grid, [1, 2, 3, 4])
    np.testing.assert_allclose(values, [0.35, 0.6, 0.6, 0.6])
    dc_grid, dc_values = accuracy_curves(config, "DC")["ours"]
    np.testing.assert_allclose(dc_grid, [0, 1, 2, 3, 4])
    np.testing.assert_allclose(dc_values, [0.25, 0.6, 0.6, 0.6, 0.6])
    assert curve_areas(config)["ours"] == pytest.approx({"PA_auc_views": 0.5375, "PA_auc_DC": 0.53})


@pytest.mark.slow
def test_an_evaluation_scans_replays_and_resumes(tiny_catalog, tmp_path):
    config = EvalConfig(seeds=[5], methods=["ours"], out=tmp_path, max_views=2, catalog=tiny_catalog.root)
    results = evaluate(config)

    report = scan_dir(tmp_path, "ours", 5) / "report.json"
    assert results["table2_online"]["ours"]["rooms"] == 1 and not results["failures"]
    for name in ("results.json", "results.md", "pa_vs_views.png", "path_length.png"):
        assert (tmp_path / name).is_file(), name
    replayed = results["table3_recomposition_ablations"]
    assert replayed["ours"]["rooms"] == 1 and replayed["no-opt"]["rooms"] == 1
    # the replay of "ours" pushes the final scene state through the same presets as the scan did
    scanned = json.loads(report.read_text())
    assert replayed["ours"]["CA"]["mean"] == pytest.approx(scanned["CA"])
    stamp = report.stat().st_mtime_ns
    again = evaluate(config)
    assert report.stat().st_mtime_ns == stamp  # resumed: nothing rescanned
    assert again["table2_online"] == results["table2_online"]
