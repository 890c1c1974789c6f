"""``recompose scene generate``: a procedural room as a SceneSpec, with an optional top-down preview.

``recompose scene generate --seed N --out F.json [--preview F.png]``; ``--split``
picks the catalog variants (test for evaluation rooms, train for training rooms) and
``--catalog`` a catalog directory: used as built when it holds one, else the default catalog is
built there (``sim.catalog.ensure_catalog``); without it, the default catalog is ensured.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

scene_app = typer.Typer(no_args_is_help=True, help="Procedural rooms (SceneSpecs).")


@scene_app.command("generate")
def generate(seed: Annotated[int, typer.Option(help="Room seed; the same seed gives the same room.")],
             out: Annotated[Path, typer.Option(help="Where to write the SceneSpec JSON.")],
             preview: Annotated[Path | None, typer.Option(help="Also write a top-down PNG here.")] = None,
             split: Annotated[str, typer.Option(help="Catalog variants to use: test or train.")] = "test",
             catalog: Annotated[Path | None, typer.Option(help="Catalog cache directory.")] = None) -> None:
    """Generate room SEED and write its SceneSpec (and preview)."""
    from sim.catalog import open_catalog
    from sim.model_geometry import ModelGeometry
    from sim.room_preview import draw_scene_preview
    from sim.rooms import generate_room

    if split not in ("test", "train"):
        raise typer.BadParameter(f"--split must be test or train, got {split!r}")
    models = open_catalog(catalog)
    geometry = ModelGeometry(models)
    spec = generate_room(seed, models, split=split, geometry=geometry)
    out.parent.mkdir(parents=True, exist_ok=True)
    spec.save(out)
    typer.echo(f"{spec.name}: {len(spec.objects)} objects -> {out}")
    if preview is not None:
        preview.parent.mkdir(parents=True, exist_ok=True)
        draw_scene_preview(spec, geometry, preview)
        typer.echo(f"preview -> {preview}")


def register(app: typer.Typer) -> None:
    app.add_typer(scene_app, name="scene")
