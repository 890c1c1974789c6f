"""The ``recompose`` command line: one typer app, one module per command group.

Each module under ``services/app/cli/`` defines its commands on a typer app; this file mounts them.
Heavy libraries (torch, open3d) are imported inside commands, never at start-up.
"""

from __future__ import annotations

import sys

import typer

from common.extras import MissingExtra, needs
from services.app.cli import (
    bench,
    catalog,
    certs,
    dataset,
    demo,
    evaluate,
    export,
    healthcheck,
    operator,
    prepare,
    recordings,
    replay,
    scene,
    score,
    segmentation,
    stack,
    train,
    view,
)

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_show_locals=False,
                  help="Online scene CAD recomposition by autonomous scanning.")

stack.register(app)
bench.register(app)
catalog.register(app)
scene.register(app)
demo.register(app)
prepare.register(app)
healthcheck.register(app)
score.register(app)
export.register(app)
evaluate.register(app)
dataset.register(app)
train.register(app)
certs.register(app)
segmentation.register(app)
recordings.register(app)
operator.register(app)
view.register(app)
replay.register(app)

COMMAND_EXTRAS: dict[str, str] = {"demo": "all", "eval": "all", "bench": "all", "train": "train",
                                  "dataset": "sim", "scene": "sim", "catalog": "mesh", "prepare": "sim",
                                  "score": "sim", "segmentation": "workstation",
                                  "scan-file": "all", "sim": "all", "replay": "workstation"}
"""The extra each command (or command group) needs; ``run`` checks its service's, ``router`` none."""


def _check_extras(app: typer.Typer) -> None:
    """Make every command of :data:`COMMAND_EXTRAS` check its extra before it runs."""
    for command in app.registered_commands:
        if command.name in COMMAND_EXTRAS:
            command.callback = needs(COMMAND_EXTRAS[command.name], f"recompose {command.name}")(command.callback)
    for group in app.registered_groups:
        if group.name in COMMAND_EXTRAS:
            for command in group.typer_instance.registered_commands:
                what = f"recompose {group.name} {command.name}"
                command.callback = needs(COMMAND_EXTRAS[group.name], what)(command.callback)


_check_extras(app)


def main() -> None:
    """Console-script entry point: a module missing from this installation's extras is one clear
    line naming the extra to install, and exit code 1."""
    try:
        app()
    except MissingExtra as error:
        typer.echo(f"error: {error}", err=True)
        sys.exit(1)
