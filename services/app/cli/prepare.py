"""``recompose prepare``: the one-shot first step of a containerised scan (docker compose).

Every service of the stack needs the CAD catalog, capture's simulated body needs the room, and
all of them must agree on one scan id that is new for each ``docker compose up`` (a reused id
would resume the last scan from its checkpoints). This command builds the catalog when the cache
lacks it, writes the room of ``--seed`` as a SceneSpec, and writes a fresh scan id into
``--scan-file`` (atomically), which the services read through ``RECOMPOSE_SCAN_FILE``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer


def prepare(seed: Annotated[int, typer.Option(help="Room seed (a generated test-split room).")] = 0,
            scene: Annotated[Path | None, typer.Option(help="Scan this SceneSpec instead of a generated room.",
                                                       exists=True, dir_okay=False)] = None,
            scene_out: Annotated[Path, typer.Option(help="Where the room's SceneSpec is written.")] = Path(
                "out/scene_spec.json"),
            scan_file: Annotated[Path, typer.Option(help="Where the fresh scan id is written.")] = Path("scan-id"),
            scan_prefix: Annotated[str, typer.Option(help="The scan id's prefix (a timestamp follows).")] = "scan",
            ) -> None:
    """Build the catalog if missing, write the room and a fresh scan id for a containerised scan."""
    from common.atomic import write_atomic
    from common.scene_spec import SceneSpec
    from sim.catalog import open_catalog
    from sim.rooms import generate_room

    catalog = open_catalog()
    spec = SceneSpec.load(scene) if scene else generate_room(seed, catalog, split="test")
    scene_out.parent.mkdir(parents=True, exist_ok=True)
    spec.save(scene_out)
    scan = f"{scan_prefix}-{int(time.time() * 1000)}"
    write_atomic(scan_file, (scan + "\n").encode())
    typer.echo(f"catalog {catalog.hash} ({len(catalog.models)} models); room {spec.name}: "
               f"{len(spec.objects)} objects -> {scene_out}; scan {scan}")


def register(app: typer.Typer) -> None:
    app.command("prepare")(prepare)
