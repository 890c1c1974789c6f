"""``recompose catalog build | import | list``: the CAD catalog (docs/architecture.md, docs/scan2cad.md).

``build`` makes the catalog in its cache directory (``common.catalog.default_catalog_dir()``
unless ``--root``), or leaves it as it is when one with the same build key is there and its mesh
files still have their recorded digests (``--force`` rebuilds), then retrieval's per-catalog
caches (model bank, embedding index), which are likewise rebuilt only when the catalog or the
retrieval weights changed. ``import`` writes a folder of meshes and a category map as a catalog
(``sim.catalog.imported``), then the same retrieval caches, and says which of its categories the
shipped networks were not trained on. All three print the catalog hash, which covers the meshes
(the hash weights record). ``list --json`` prints one JSON object, ``{"models": [...],
"categories": [...], "hash", "mesh_libraries", "root"}``, and nothing else, on stdout.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from common.catalog import (
    INDEX_FILE,
    Catalog,
    CatalogNotFound,
    default_catalog_dir,
    untrained_category_warning,
)

catalog_app = typer.Typer(no_args_is_help=True, help="The CAD catalog: procedural, or imported from meshes.")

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
    catalog = None if force else ensure_catalog(root, seed=seed, variants_per_category=variants)
    if catalog is not None and catalog.origin == "imported":
        raise typer.BadParameter(f"{catalog.root} holds an imported catalog; pass --force to build the procedural "
                                 "one over it", param_hint="--root")
    changed = catalog.verify() if catalog is not None else []
    if changed:
        typer.echo(f"catalog at {catalog.root}: {len(changed)} mesh files differ from their digests "
                   f"({', '.join(changed[:5])}); rebuilding", err=True)
    if catalog is None or changed:
        catalog = build_catalog(root if root is not None else default_catalog_dir(), seed=seed, variants_per_category=variants)
    typer.echo(f"catalog {catalog.hash} (content hash): {len(catalog.models)} models in {len(catalog.categories)} "
               f"categories at {catalog.root}, built with {_libraries(catalog)} ({time.perf_counter() - started:.1f} s)")
    from services.retrieval.worker import prepare_catalog

    typer.echo(prepare_catalog(catalog))


@catalog_app.command("import")
def import_meshes(source: Annotated[Path, typer.Argument(help="Folder of meshes (obj, ply, glb, gltf, stl, off).",
                                                         exists=True, file_okay=False)],
                  category_map: Annotated[Path, typer.Option(
                      "--map", help="CSV or JSON: model_id and/or file -> category (+ symmetry, split, family).",
                      exists=True, dir_okay=False)],
                  root: Annotated[Path, typer.Option("--root", help="Directory to write the catalog into.")],
                  frame: Annotated[str, typer.Option(help="Axes of the meshes: canonical (+z up, front -y) or "
                                                          "shapenet (+y up, front -z).")] = "canonical",
                  unit_m: Annotated[float, typer.Option(help="Metres per mesh unit (0.01 for centimetres).")] = 1.0,
                  seed: Annotated[int, typer.Option(help="Seed of the train/test split of rows without one.")] = 0,
                  force: Annotated[bool, typer.Option(help="Replace a catalog already at --root.")] = False,
                  progress: Annotated[bool, typer.Option(help="Show a progress bar on stderr.")] = True) -> None:
    """Import a folder of meshes as a catalog retrieval can search (ShapeNet / 3D-FUTURE style category map)."""
    from sim.catalog.imported import FRAMES, ImportConfig, import_catalog

    if frame not in FRAMES:
        raise typer.BadParameter(f"expected one of {', '.join(FRAMES)}, got {frame!r}", param_hint="--frame")
    if not unit_m > 0:
        raise typer.BadParameter(f"must be positive, got {unit_m}", param_hint="--unit-m")
    if (root / INDEX_FILE).is_file() and not force:
        raise typer.BadParameter(f"a catalog is already at {root}; pass --force to replace it", param_hint="--root")
    started = time.perf_counter()
    try:
        catalog = import_catalog(source, category_map, root, ImportConfig(frame=frame, unit_m=unit_m, seed=seed),
                                 progress=progress)
    except ValueError as exc:  # a bad map or mesh: one clear line; what was at --root stays
        raise typer.BadParameter(str(exc)) from exc
    typer.echo(f"catalog {catalog.hash} (content hash): {len(catalog.models)} models in {len(catalog.categories)} "
               f"categories ({', '.join(catalog.categories)}) imported at {catalog.root} "
               f"({time.perf_counter() - started:.1f} s)")
    warning = untrained_category_warning(catalog.categories)
    if warning:
        typer.echo(f"warning: {warning}", err=True)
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
    typer.echo(f"catalog {catalog.hash} (content hash) at {catalog.root}: {len(catalog.models)} models, "
               f"built with {_libraries(catalog)}")
    for model in catalog.models:
        width, depth, height = model.extents
        typer.echo(f"  {model.id:16s} {model.family:20s} {width:5.2f} x {depth:5.2f} x {height:5.2f} m  "
                   f"{model.symmetry:4s} {model.split}")


def _libraries(catalog: Catalog) -> str:
    """The mesh libraries that built ``catalog``, as "manifold3d 3.5.4, trimesh 5.2.0"."""
    return ", ".join(f"{name} {version}" for name, version in catalog.mesh_libraries.items()) or "unrecorded libraries"


def register(app: typer.Typer) -> None:
    app.add_typer(catalog_app, name="catalog")
