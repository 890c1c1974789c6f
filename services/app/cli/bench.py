"""``recompose bench NAME [--json]``: one performance benchmark, figures as JSON on stdout."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer


def bench(name: Annotated[str, typer.Argument(
              help="transport, soak, sim, fusion, perception, retrieval, planner, segmentation, robot, localisation")],
          as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object only.")] = False,
          quick: Annotated[bool, typer.Option(help="A shorter run (fewer samples).")] = False,
          held_out: Annotated[Path | None, typer.Option(
              help="Held-out dataset directory (segmentation; default $RECOMPOSE_DATA/segmentation_test).")] = None,
          ) -> None:
    """Run benchmark NAME and print {"bench": NAME, "figures": {...}}."""
    from services.app.bench import BENCHES, bench_runner

    if name not in BENCHES:
        raise typer.BadParameter(f"unknown benchmark {name!r}; known: {', '.join(sorted(BENCHES))}")
    if held_out is not None and name not in HELD_OUT_BENCHES:
        raise typer.BadParameter(f"--held-out is an option of {', '.join(HELD_OUT_BENCHES)} only", param_hint="--held-out")
    figures = bench_runner(name)(quick=quick, **({"held_out": held_out} if held_out is not None else {}))
    result = {"bench": name, "figures": figures}
    if as_json:
        typer.echo(json.dumps(result))
        return
    typer.echo(f"bench {name}")
    for key, value in figures.items():
        typer.echo(f"  {key:32s} {value:.4g}" if isinstance(value, float) else f"  {key:32s} {value}")


HELD_OUT_BENCHES = ("segmentation",)
"""Benchmarks whose held-out data ``--held-out`` can point at."""


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)
