"""``recompose eval``: the benchmark over many rooms, in paper-style tables (paper §6; docs/metrics.md).

Scans run one at a time (so compute times are not inflated by each other), each through the
same runner as ``recompose demo``, into ``OUT/scans/<method>/seed-<n>/``; a scan whose
``report.json`` exists is not run again, so an interrupted evaluation resumes where it stopped.
Table 3 (recomposition ablations) is computed without rescanning, by replaying the final
SceneState recorded in each ``ours`` scan through each perception/retrieval preset
(:mod:`services.app.rescore`). The tables are mean ± std over rooms; plots show accuracy versus
the number of views (from each scan's per-iteration recompositions) and path length per method.
"""

from __future__ import annotations

import json
import logging
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.app.scan import DemoConfig, run_demo
from services.planner.methods import NBV_ABLATIONS

log = logging.getLogger(__name__)

ONLINE = ("ours", "classical", "coverage", "frontier", "random")
"""Table 2: online methods (paper §6.4)."""
RECOMPOSITION_ABLATIONS = ("no-layout", "no-pose-weight", "no-opt", "no-geo")
"""Table 3: recomposition ablations, replayed on the ``ours`` scans (paper §6.5)."""

TABLE2 = ("DC", "TC", "NBV", "SC", "CA", "PA", "PE", "GE", "ATE_m", "ATE_odometry_m", "ARE_deg")
TABLE3 = ("CA", "PA", "TE", "RE", "SE", "GE")
TABLE4 = ("DC", "TC", "NBV", "CA", "PA", "PE", "GE")
LOWER_IS_BETTER = {"DC", "TC", "NBV", "SC", "PE", "TE", "RE", "SE", "GE", "ATE_m", "ATE_odometry_m", "ARE_deg"}


@dataclass
class EvalConfig:
    """One evaluation run."""

    seeds: list[int]
    """Room seeds (test-split rooms)."""
    methods: list[str] = field(default_factory=lambda: [*ONLINE, *NBV_ABLATIONS])
    """Methods scanned (Tables 2 and 4)."""
    out: Path = Path("out/eval")
    max_views: int = 40
    renderer: str = "raycast"
    """Simulator renderer; the pipeline never looks at colour, so the faster raycast is the default."""
    replay: bool = True
    """Compute Table 3 by replaying the ``ours`` scans."""
    catalog: Path | None = None
    timeout_s: float = 1800.0
    """Per scan."""
    segmentation: str = "learned"
    """Masks of every scan: a segmentation expert preset, or "oracle" (services.app.scan.DemoConfig)."""
    odometry_model: str = "drift"
    """The simulated base's odometry: "drift" (a real base's errors) or "perfect"."""
    localisation: bool = True
    """Fusion registers frames against its map to correct odometry's drift."""


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` -> 0..9, ``"1,4,7"`` -> [1, 4, 7], or a mix (``"0-2,9"``)."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        low, _, high = part.partition("-")
        try:
            seeds.extend(range(int(low), int(high) + 1) if high else [int(low)])
        except ValueError as exc:
            raise ValueError(f"seeds: expected e.g. 0-9 or 1,4,7, got {text!r}") from exc
    if not seeds:
        raise ValueError(f"seeds: no seed in {text!r}")
    return sorted(set(seeds))


def scan_dir(out: Path, method: str, seed: int) -> Path:
    return Path(out) / "scans" / method / f"seed-{seed}"


def run_scans(config: EvalConfig, on_scan: Callable[[str, int, dict | None], None] | None = None) -> None:
    """Run every (method, seed) scan that has no report yet, one at a time."""
    for method in config.methods:
        for seed in config.seeds:
            directory = scan_dir(config.out, method, seed)
            if (directory / "report.json").exists():
                continue
            demo = DemoConfig(out=directory, seed=seed, method=method, max_views=config.max_views,
                              renderer=config.renderer, catalog=config.catalog, timeout_s=config.timeout_s,
                              segmentation=config.segmentation, odometry_model=config.odometry_model,
                              localisation=config.localisation)
            try:
                report = run_demo(demo)
                (directory / "failure.txt").unlink(missing_ok=True)
            except Exception:
                directory.mkdir(parents=True, exist_ok=True)
                (directory / "failure.txt").write_text(traceback.format_exc())
                log.exception("scan %s seed %d failed", method, seed)
                report = None
            if on_scan:
                on_scan(method, seed, report)


def _reports(out: Path, method: str, seeds: list[int], kind: str = "scans") -> list[dict[str, Any]]:
    reports = []
    for seed in seeds:
        path = (scan_dir(out, method, seed) / "report.json" if kind == "scans"
                else Path(out) / "replay" / method / f"seed-{seed}.json")
        if path.exists():
            reports.append(json.loads(path.read_text()))
    return reports


def summarise(reports: list[dict[str, Any]], columns: tuple[str, ...]) -> dict[str, Any]:
    """Mean and std of each column over the rooms that have it."""
    summary: dict[str, Any] = {"rooms": len(reports)}
    for column in columns:
        values = [r[column] for r in reports if isinstance(r.get(column), (int, float))]
        summary[column] = ({"mean": float(np.mean(values)), "std": float(np.std(values)), "n": len(values)}
                           if values else None)
    return summary


def aggregate(config: EvalConfig) -> dict[str, Any]:
    """``results.json``: the three tables, per method, over the configured seeds."""
    scanned = set(config.methods)
    tables = {
        "table2_online": {m: summarise(_reports(config.out, m, config.seeds), TABLE2)
                          for m in ONLINE if m in scanned},
        "table3_recomposition_ablations": {m: summarise(_reports(config.out, m, config.seeds, "replay"), TABLE3)
                                           for m in ("ours", *RECOMPOSITION_ABLATIONS)
                                           if (Path(config.out) / "replay" / m).exists()},
        "table4_nbv_ablations": {m: summarise(_reports(config.out, m, config.seeds), TABLE4)
                                 for m in (*NBV_ABLATIONS, "ours") if m in scanned},
    }
    failures = sorted(str(p.parent.relative_to(config.out)) for p in Path(config.out).glob("scans/*/*/failure.txt"))
    return {"seeds": config.seeds, "max_views": config.max_views, "renderer": config.renderer,
            "segmentation": config.segmentation, "odometry": config.odometry_model,
            "localisation": config.localisation, "failures": failures, **tables}


def _cell(stat: dict[str, Any] | None, column: str) -> str:
    if not stat:
        return "–"
    digits = 1 if column in ("DC", "NBV") else 3
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def markdown_table(title: str, rows: dict[str, dict[str, Any]], columns: tuple[str, ...]) -> str:
    """One paper-style table (arrows say which way is better)."""
    arrows = [f"{c} {'↓' if c in LOWER_IS_BETTER else '↑'}" for c in columns]
    lines = [f"### {title}", "", "| method | rooms | " + " | ".join(arrows) + " |",
             "|---|---|" + "---|" * len(columns)]
    for method, summary in rows.items():
        lines.append(f"| {method} | {summary['rooms']} | "
                     + " | ".join(_cell(summary.get(c), c) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def write_markdown(results: dict[str, Any], path: Path) -> None:
    seeds = results["seeds"]
    span = f"{seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else ",".join(map(str, seeds))
    text = [f"# recompose evaluation: {len(seeds)} rooms (seeds {span}), max {results['max_views']} views\n",
            f"Masks {results.get('segmentation', 'learned')}, {results.get('odometry', 'drift')} odometry, "
            f"localisation {'on' if results.get('localisation', True) else 'off'}, {results['renderer']} renderer.\n",
            "Mean ± std over rooms. DC metres, TC minutes, SC GB (peak summed PSS of all services).\n",
            markdown_table("Table 2 — online methods", results["table2_online"], TABLE2),
            markdown_table("Table 3 — recomposition ablations (replayed on the ours scans)",
                           results["table3_recomposition_ablations"], TABLE3),
            markdown_table("Table 4 — NBV ablations", results["table4_nbv_ablations"], TABLE4)]
    if results.get("curve_areas"):
        text += ["### Area under the PA curves (each room's last value carried forward)", "",
                 "| method | PA over views 1..max | PA over DC 0..longest |", "|---|---|---|"]
        text += ["| " + " | ".join([method, *(f"{areas[key]:.3f}" if key in areas else "–"
                                               for key in ("PA_auc_views", "PA_auc_DC"))]) + " |"
                 for method, areas in results["curve_areas"].items()] + [""]
    if results.get("counterfactual_nbv"):
        counterfactual = results["counterfactual_nbv"]
        text += [f"### NBV ablations, counterfactually (on the {counterfactual['states']} states of the "
                 f"{counterfactual['rooms']} ours scans; ours replayed its own goal on {counterfactual['replayed']})", "",
                 "| ablation | chose another view: share of states | per room, mean ± std |", "|---|---|---|"]
        text += [f"| {method} | {counterfactual[method]['share']:.3f} | {counterfactual[method]['mean']:.3f} ± "
                 f"{counterfactual[method]['std']:.3f} |" for method in NBV_ABLATIONS
                 if counterfactual.get(method, {}).get("share") is not None] + [""]
    if results["failures"]:
        text.append("Failed scans (see failure.txt in each): " + ", ".join(results["failures"]) + "\n")
    path.write_text("\n".join(text))


def room_progress(directory: Path, scorer_for: Callable[[Path], Any]) -> list[dict[str, Any]]:
    """A scan's per-iteration figures: report.json's ``progress``, or for a report written before
    it existed, its recompositions.jsonl scored afresh (views only; no DC)."""
    report = json.loads((directory / "report.json").read_text())
    if report.get("progress"):
        return report["progress"]
    history = directory / "recompositions.jsonl"
    if not history.exists():
        return []
    scorer = scorer_for(directory)
    rows = []
    for line in history.read_text().splitlines():
        entry = json.loads(line)
        figures = scorer.score(entry).figures
        rows.append({"iteration": int(entry["iteration"]), "views": int(entry["iteration"]) + 1,
                     **{name: figures[name] for name in ("CA", "PA", "GE")}})
    return rows


def carried(rows: list[dict[str, Any]], axis: str, grid: np.ndarray, metric: str = "PA") -> np.ndarray:
    """``metric`` at each ``grid`` value of ``axis`` ("views" or "DC"): the value of the last
    iteration at or before it, carried forward past the scan's end; 0 before the first recomposition."""
    points = sorted((row[axis], row[metric]) for row in rows if row.get(axis) is not None and row.get(metric) is not None)
    values = np.zeros(len(grid))
    for position, value in points:
        values[np.asarray(grid) >= position] = value
    return values


Progress = dict[str, list[list[dict[str, Any]]]]
"""Per method, each scanned room's :func:`room_progress`."""


def scans_progress(config: EvalConfig) -> Progress:
    """Every scanned room's per-iteration figures, read (or rescored) once for all the curves."""
    from common.scene_spec import SceneSpec
    from sim.catalog import open_catalog
    from sim.metrics import RecompositionScorer
    from sim.model_geometry import ModelGeometry

    geometry = ModelGeometry(open_catalog(config.catalog))

    def scorer_for(directory: Path) -> RecompositionScorer:
        return RecompositionScorer(SceneSpec.load(directory / "scene_spec.json"), geometry)

    return {method: [room_progress(scan_dir(config.out, method, seed), scorer_for) for seed in config.seeds
                     if (scan_dir(config.out, method, seed) / "report.json").exists()]
            for method in config.methods}


def accuracy_curves(config: EvalConfig, axis: str = "views", metric: str = "PA", progress: Progress | None = None
                    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per method: a grid of ``axis`` (views 1..max_views, or DC metres 0..the longest scan in
    1 m steps) and the mean over rooms of ``metric`` carried forward (a room that stopped keeps its
    last value: no survivor bias). ``progress``: :func:`scans_progress` when already read."""
    progress = scans_progress(config) if progress is None else progress
    if axis == "views":
        grid = np.arange(1, config.max_views + 1, dtype=float)
    else:
        longest = max((row.get(axis) or 0.0 for rooms in progress.values() for rows in rooms for row in rows), default=0.0)
        grid = np.arange(0.0, np.ceil(longest) + 1.0)
    curves = {}
    for method, rooms in progress.items():
        rooms = [rows for rows in rooms if any(row.get(axis) is not None for row in rows)]
        if rooms:
            curves[method] = (grid, np.mean([carried(rows, axis, grid, metric) for rows in rooms], axis=0))
    return curves


def curve_areas(config: EvalConfig, progress: Progress | None = None) -> dict[str, dict[str, float]]:
    """Per method, the normalised area under the carried-forward PA curves: the mean PA over views
    1..max_views (``PA_auc_views``) and over DC 0..the longest scan's metres (``PA_auc_DC``)."""
    progress = scans_progress(config) if progress is None else progress
    areas: dict[str, dict[str, float]] = {}
    for axis in ("views", "DC"):
        for method, (_, values) in accuracy_curves(config, axis, progress=progress).items():
            areas.setdefault(method, {})[f"PA_auc_{axis}"] = float(np.mean(values))
    return areas


def write_plots(config: EvalConfig, results: dict[str, Any], progress: Progress | None = None) -> list[Path]:
    """``pa_vs_views.png``, ``pa_vs_dc.png`` and ``path_length.png`` in the output directory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for axis, label, name in (("views", "views", "pa_vs_views.png"), ("DC", "path length DC (m)", "pa_vs_dc.png")):
        curves = accuracy_curves(config, axis, progress=progress)
        if not curves:
            continue
        figure, axes = plt.subplots(figsize=(6, 4))
        for method, (grid, values) in curves.items():
            axes.plot(grid, values, marker="." if axis == "views" else None, label=method)
        axes.set(xlabel=label, ylabel="PA (each room's last value carried forward)",
                 title=f"Pose accuracy versus {label}", ylim=(0, 1))
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
        figure.tight_layout()
        written.append(Path(config.out) / name)
        figure.savefig(written[-1], dpi=120)
        plt.close(figure)
    rows = {**results["table2_online"], **results["table4_nbv_ablations"]}
    rows = {m: s for m, s in rows.items() if s.get("DC")}
    if rows:
        figure, axes = plt.subplots(figsize=(6, 4))
        names = list(rows)
        axes.bar(names, [rows[m]["DC"]["mean"] for m in names], yerr=[rows[m]["DC"]["std"] for m in names],
                 color="tab:blue", alpha=0.8, capsize=3)
        axes.set(ylabel="path length DC (m)", title="Path length per method")
        axes.tick_params(axis="x", rotation=30)
        figure.tight_layout()
        written.append(Path(config.out) / "path_length.png")
        figure.savefig(written[-1], dpi=120)
        plt.close(figure)
    return written


def counterfactual_nbv(config: EvalConfig) -> dict[str, Any]:
    """Per NBV ablation, how often it would have chosen another view than ``ours`` on the states
    of the ``ours`` scans (services.planner.counterfactual): pooled over every state (``share``)
    and per room (mean ± std), each room's replay kept in ``OUT/counterfactual/seed-<n>.json``."""
    from common.catalog import Catalog
    from services.planner.counterfactual import replay_counterfactuals
    from services.planner.loop import ScanLoopConfig
    from services.planner.service import catalog_samples
    from sim.catalog import open_catalog

    loop = ScanLoopConfig(max_views=config.max_views)  # as the scans' planner ran
    samples = None
    rooms = []
    for seed in config.seeds:
        recording = scan_dir(config.out, "ours", seed) / "recording.mcap"
        target = Path(config.out) / "counterfactual" / f"seed-{seed}.json"
        if not target.exists() and recording.exists():
            if samples is None:
                samples = catalog_samples(Catalog.load(open_catalog(config.catalog).root), loop.interest.objects.cad_samples)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(json.dumps(replay_counterfactuals(recording, samples, config=loop).to_dict(), indent=1))
        if target.exists():
            rooms.append(json.loads(target.read_text()))
    if not rooms:
        return {}
    states = sum(room["states"] for room in rooms)
    summary: dict[str, Any] = {"rooms": len(rooms), "states": states,
                               "replayed": sum(room["replayed"] for room in rooms)}
    for method in NBV_ABLATIONS:
        shares = [room["share_different"][method] for room in rooms if room["share_different"].get(method) is not None]
        summary[method] = {"share": sum(room["different"][method] for room in rooms) / states if states else None,
                           "mean": float(np.mean(shares)) if shares else None,
                           "std": float(np.std(shares)) if shares else None}
    return summary


def evaluate(config: EvalConfig, on_scan: Callable[[str, int, dict | None], None] | None = None) -> dict[str, Any]:
    """Scan, replay, aggregate, write results.json, results.md and the plots."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    run_scans(config, on_scan)
    if config.replay and "ours" in config.methods:
        from services.app.rescore import replay_ablations

        replay_ablations(out, config.seeds, ("ours", *RECOMPOSITION_ABLATIONS), config.catalog)
    progress = scans_progress(config)
    results = {**aggregate(config), "curve_areas": curve_areas(config, progress)}
    if "ours" in config.methods:
        results["counterfactual_nbv"] = counterfactual_nbv(config)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    write_markdown(results, out / "results.md")
    write_plots(config, results, progress)
    return results
