"""``recompose catalog build | list``: the procedural CAD catalog (DESIGN §5, §6 "Data").

``build`` makes the catalog in its cache directory (``common.catalog.default_catalog_dir()``
unless ``--root``), or leaves it as it is when one with the same parameters is there (``--force``
rebuilds), then retrieval's per-catalog caches (model bank, embedding index), which are likewise
rebuilt only when the catalog or the retrieval weights changed. ``list --json`` prints one JSON object, ``{"models": [...], "categories": [...],
"hash", "root"}``, and nothing else, on stdout.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from common.catalog import Catalog, CatalogNotFound, default_catalog_dir

catalog_app = typer.Typer(no_args_is_help=True, help="The procedural CAD catalog.")

RootOption = Annotated[Path | None, typer.Option("--root", help="Catalog directory (default: the cache directory).")]


@catalog_app.command("build")
def build(root: RootOption = None,
          seed: Annotated[int, typer.Option(help="Catalog seed; the same seed gives the same models.")] = 0,
          variants: Annotated[int, typer.Option(help="Variants per category (>= 2).")] = 12,
          force: Annotated[bool, typer.Option(help="Rebuild even when an up-to-date catalog is there.")] = False) -> None:
    """Build the catalog (all categories) unless an up-to-date one exists."""
    from sim.catalog import build_catalog, ensure_catalog

    if variants < 2:
        raise typer.BadParameter(f"--variants must be >= 2 (a train and a test variant), got {variants}")
    started = time.perf_counter()
    if force:
        catalog = build_catalog(root if root is not None else default_catalog_dir(), seed=seed, variants_per_category=variants)
    else:
        catalog = ensure_catalog(root, seed=seed, variants_per_category=variants)
    typer.echo(f"catalog {catalog.hash}: {len(catalog.models)} models in {len(catalog.categories)} categories "
               f"at {catalog.root} ({time.perf_counter() - started:.1f} s)")
    from services.retrieval.worker import prepare_catalog

    typer.echo(prepare_catalog(catalog))


@catalog_app.command("list")
def list_models(root: RootOption = None,
                as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object only.")] = False) -> None:
    """List the catalog's models (id, category, family, extents, symmetry, split, mesh)."""
    try:
        catalog = Catalog.load(root)
    except CatalogNotFound as error:
        typer.echo(str(error), err=True)
        raise typer.Exit(1) from error
    if as_json:
        typer.echo(json.dumps(catalog.to_json()))
        return
    typer.echo(f"catalog {catalog.hash} at {catalog.root}: {len(catalog.models)} models")
    for model in catalog.models:
        width, depth, height = model.extents
        typer.echo(f"  {model.id:16s} {model.family:20s} {width:5.2f} x {depth:5.2f} x {height:5.2f} m  "
                   f"{model.symmetry:4s} {model.split}")


def register(app: typer.Typer) -> None:
    app.add_typer(catalog_app, name="catalog")
