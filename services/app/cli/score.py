"""``recompose score``: a recomposition.json scored against the room it came from, from files.

The same scorer as a scan's ``report.json`` (``sim.metrics.recomposition_metrics``): CA, PA, PE,
TE, RE, SE and GE against the room's SceneSpec, with the CAD geometry from the catalog. It is how
a scan that ran without the demo runner (docker compose, a deployment) gets its figures.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def score(prediction: Annotated[Path, typer.Argument(help="recomposition.json to score.", exists=True,
                                                     dir_okay=False)],
          truth: Annotated[Path, typer.Argument(help="The room's SceneSpec (scene_spec.json).", exists=True,
                                                dir_okay=False)],
          catalog: Annotated[Path | None, typer.Option(help="Catalog root (default: the cache dir).")] = None,
          as_json: Annotated[bool, typer.Option("--json", help="Print the figures and matches as JSON.")] = False,
          ) -> None:
    """Score PREDICTION against TRUTH: category, pose and geometry accuracy per object."""
    from common.scene_spec import SceneSpec
    from sim.catalog import open_catalog
    from sim.metrics import recomposition_metrics
    from sim.model_geometry import ModelGeometry

    try:
        recomposition = json.loads(prediction.read_text())
        spec = SceneSpec.load(truth)
        metrics = recomposition_metrics(spec, recomposition, ModelGeometry(open_catalog(catalog)))
    except ValueError as exc:  # a malformed file: one clear line, not a traceback
        raise typer.BadParameter(str(exc)) from exc
    if as_json:
        typer.echo(json.dumps(metrics.to_dict(), indent=1))
        return
    typer.echo("  ".join(f"{name} {value:.3f}" if isinstance(value, float) else f"{name} {value}"
                         for name, value in metrics.figures.items()))


def register(app: typer.Typer) -> None:
    app.command("score")(score)
