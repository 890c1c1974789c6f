"""``recompose score``: any recomposition scored against any ground truth, from files.

PRED and GT may each be a recomposition.json, a SceneSpec or a Scan2CAD annotation, told apart by
content (:mod:`services.app.scene_files`; docs/scan2cad.md). ``--protocol default`` gives the
scan report's figures (``sim.metrics.recomposition_metrics``): CA, PA, PE, TE, RE, SE and GE, with
the CAD geometry from the catalog; a recomposition.json scored against its room's SceneSpec gets
exactly its ``report.json`` figures. It is how a scan that ran without the demo runner (docker
compose, a deployment) gets its figures. ``--protocol scan2cad`` gives the Scan2CAD benchmark's
alignment accuracy, instance- and class-averaged (``sim.scan2cad_metrics``).
"""

from __future__ import annotations

import json
from enum import Enum
from functools import cache
from pathlib import Path
from typing import Annotated

import typer


class Protocol(str, Enum):
    default = "default"
    scan2cad = "scan2cad"


def score(prediction: Annotated[Path, typer.Argument(
              help="The prediction: recomposition.json, a SceneSpec or a Scan2CAD annotation.", exists=True,
              dir_okay=False)],
          truth: Annotated[Path, typer.Argument(
              help="The ground truth: the room's SceneSpec (scene_spec.json), a recomposition.json or a Scan2CAD "
                   "annotation.", exists=True, dir_okay=False)],
          catalog: Annotated[Path | None, typer.Option(help="Catalog root (default: the cache dir).")] = None,
          as_json: Annotated[bool, typer.Option("--json", help="Print the figures and matches as JSON.")] = False,
          protocol: Annotated[Protocol, typer.Option(
              help="default: the paper's CA, PA, PE, TE, RE, SE, GE; scan2cad: the Scan2CAD benchmark's "
                   "alignment accuracy.")] = Protocol.default,
          scan: Annotated[str | None, typer.Option(
              help="The scan (id_scan) of a Scan2CAD file that holds several.")] = None,
          ) -> None:
    """Score PREDICTION against TRUTH: category, pose and geometry accuracy per object."""
    from services.app.scene_files import default_metrics, load_scene_file, scan2cad_metrics
    from sim.catalog import open_catalog
    from sim.model_geometry import ModelGeometry

    @cache
    def geometry() -> ModelGeometry:
        return ModelGeometry(open_catalog(catalog))

    try:
        predicted, true = load_scene_file(prediction, scan), load_scene_file(truth, scan)
        if protocol is Protocol.scan2cad:
            metrics = scan2cad_metrics(predicted, true, geometry)
        else:
            metrics = default_metrics(predicted, true, geometry())
    except ValueError as exc:  # a malformed file: one clear line, not a traceback
        raise typer.BadParameter(str(exc)) from exc
    if as_json:
        typer.echo(json.dumps(metrics.to_dict(), indent=1))
        return
    if protocol is Protocol.scan2cad:
        figures = {"class_accuracy": metrics.class_accuracy, "instance_accuracy": metrics.instance_accuracy,
                   "n_gt": metrics.n_gt, "n_pred": metrics.n_pred}
        per_class = "  ".join(f"{name} {counts['n_good']}/{counts['n_total']}"
                              for name, counts in metrics.per_class.items())
        typer.echo(f"{_line(figures)}  ({per_class or 'no ground truth'})")
        return
    typer.echo(_line(metrics.figures))


def _line(figures: dict[str, float | int | None]) -> str:
    return "  ".join(f"{name} {value:.3f}" if isinstance(value, float) else f"{name} {value}"
                     for name, value in figures.items())


def register(app: typer.Typer) -> None:
    app.command("score")(score)
