"""``recompose bench NAME [--json]``: one performance benchmark, figures as JSON on stdout."""

from __future__ import annotations

import json
from typing import Annotated

import typer


def bench(name: Annotated[str, typer.Argument(help="transport, sim, fusion, perception, retrieval, planner")],
          as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object only.")] = False,
          quick: Annotated[bool, typer.Option(help="A shorter run (fewer samples).")] = False) -> None:
    """Run benchmark NAME and print {"bench": NAME, "figures": {...}}."""
    from services.app.bench import BENCHES, bench_runner

    if name not in BENCHES:
        raise typer.BadParameter(f"unknown benchmark {name!r}; known: {', '.join(sorted(BENCHES))}")
    figures = bench_runner(name)(quick=quick)
    result = {"bench": name, "figures": figures}
    if as_json:
        typer.echo(json.dumps(result))
        return
    typer.echo(f"bench {name}")
    for key, value in figures.items():
        typer.echo(f"  {key:32s} {value:.4g}" if isinstance(value, float) else f"  {key:32s} {value}")


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)
