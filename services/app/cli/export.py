"""``recompose export --format scan2cad``: a recomposition (or a SceneSpec) as a Scan2CAD annotation.

Writes a ``full_annotations.json`` of one scan (docs/scan2cad.md): every object becomes an aligned
model with its ShapeNet synset (``catid_cad``), its catalog id (``id_cad``), its pose in Scan2CAD's
y-up frames, and its model's bounding box and symmetry from the catalog index (no mesh is read).
``recompose score`` reads the file back on either side, so an export scores as its source does.
"""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer


class ExportFormat(str, Enum):
    scan2cad = "scan2cad"


def export(source: Annotated[Path, typer.Argument(help="recomposition.json (or a SceneSpec) to export.", exists=True,
                                                  dir_okay=False)],
           export_format: Annotated[ExportFormat, typer.Option("--format", help="scan2cad.")],
           out: Annotated[Path, typer.Option("--out", "-o", help="Annotation file to write (.json).")],
           catalog: Annotated[Path | None, typer.Option(help="Catalog root (default: the cache dir).")] = None,
           scan_id: Annotated[str | None, typer.Option(
               help="The scan's id_scan (default: the name of SOURCE's folder).")] = None,
           ) -> None:
    """Export SOURCE's placed objects in another dataset's format."""
    from common.catalog import Catalog, CatalogNotFound, CatalogOutdated
    from services.app.scene_files import load_scene_file, scan2cad_export

    try:
        scene = load_scene_file(source)
        if scene.format == "scan2cad":
            raise ValueError(f"{source}: already a Scan2CAD annotation")
        annotation = scan2cad_export(scene, Catalog.load(catalog), scan_id or source.resolve().parent.name)
    except (CatalogNotFound, CatalogOutdated) as exc:
        raise typer.BadParameter(str(exc), param_hint="--catalog") from exc
    except ValueError as exc:  # a malformed file: one clear line, not a traceback
        raise typer.BadParameter(str(exc)) from exc
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(annotation, indent=1))
    typer.echo(f"wrote {out} ({export_format.value}): scan {annotation[0]['id_scan']!r}, "
               f"{annotation[0]['n_aligned_models']} aligned models")


def register(app: typer.Typer) -> None:
    app.command("export")(export)
