"""The ``recompose`` command line (DESIGN §5): one typer app, one module per command group.

Each module under ``services/app/cli/`` defines its commands on a typer app; this file mounts them.
Heavy libraries (torch, open3d) are imported inside commands, never at start-up.
"""

from __future__ import annotations

import typer

from services.app.cli import bench, catalog, dataset, demo, evaluate, scene, stack, train

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_show_locals=False,
                  help="Online scene CAD recomposition by autonomous scanning.")
stack.register(app)
bench.register(app)
catalog.register(app)
scene.register(app)
demo.register(app)
evaluate.register(app)
dataset.register(app)
train.register(app)


def main() -> None:
    """Console-script entry point."""
    app()
