"""``recompose eval``: scan many rooms with several methods and tabulate the paper's metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def evaluate(seeds: Annotated[str, typer.Option(help="Room seeds, e.g. 0-9 or 1,4,7.")],
             methods: Annotated[str | None, typer.Option(help="Comma-separated methods (default: the online "
                                                              "methods and the NBV ablations).")] = None,
             out: Annotated[Path, typer.Option(help="Output directory (resumes what is there).")] = Path("out/eval"),
             max_views: Annotated[int, typer.Option(min=1, help="View budget per scan.")] = 40,
             renderer: Annotated[str, typer.Option(help="raycast (fast) or pybullet.")] = "raycast",
             segmentation: Annotated[str, typer.Option(
                 help="Masks: learned (the trained network), classical, or oracle (simulator ground truth "
                 "through its error model).")] = "learned",
             odometry_model: Annotated[str, typer.Option(
                 help="The simulated base's odometry: drift (a real base's errors) or perfect.")] = "drift",
             localisation: Annotated[bool, typer.Option(
                 help="Register frames against the map to correct odometry's drift.")] = True,
             replay: Annotated[bool, typer.Option(help="Table 3 by replaying the ours scans.")] = True,
             catalog: Annotated[Path | None, typer.Option(help="Catalog root (default: the cache dir).")] = None,
             ) -> None:
    """Run the benchmark; write results.json, results.md and plots into OUT."""
    from rich.console import Console

    from services.app.evaluation import NBV_ABLATIONS, ONLINE, EvalConfig, parse_seeds
    from services.app.evaluation import evaluate as run
    from services.planner.methods import METHODS
    from sim.odometry import MODELS

    console = Console(stderr=True)
    try:
        chosen = [m.strip() for m in methods.split(",")] if methods else [*ONLINE, *NBV_ABLATIONS]
        unknown = [m for m in chosen if m not in METHODS]
        if unknown:
            raise ValueError(f"unknown methods {unknown}; known: {', '.join(METHODS)}")
        if odometry_model not in MODELS:
            raise ValueError(f"unknown odometry model {odometry_model!r}; known: {', '.join(MODELS)}")
        config = EvalConfig(seeds=parse_seeds(seeds), methods=chosen, out=out, max_views=max_views,
                            renderer=renderer, replay=replay, catalog=catalog, segmentation=segmentation,
                            odometry_model=odometry_model, localisation=localisation)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    total = len(config.seeds) * len(config.methods)

    def on_scan(method: str, seed: int, report: dict | None) -> None:
        status = (f"PA {report['PA']:.3f} DC {report['DC']:.1f} m NBV {report['NBV']}" if report
                  else "[red]failed[/red] (see failure.txt)")
        console.print(f"{method:20s} seed {seed:4d}: {status}")

    console.print(f"evaluating {total} scans into {out} (finished scans are kept and skipped)")
    run(config, on_scan)
    console.print((out / "results.md").read_text())


def register(app: typer.Typer) -> None:
    app.command("eval")(evaluate)
