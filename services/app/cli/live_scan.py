"""Running a whole-stack scan from a command: a live progress line, and clear exits on failure."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import typer

T = TypeVar("T")


def run_live(what: str, run: Callable[[Callable], T], errors: tuple[type[BaseException], ...] = ()) -> T:
    """``run(on_progress)`` with the scan's progress line on stderr; SIGTERM/SIGINT stop the whole
    stack and exit 128 + signal, a StackError, ValueError or one of ``errors`` exits 1 with the reason."""
    from rich.console import Console
    from rich.live import Live

    from services.app.launcher import Interrupted, StackError, raise_on_termination

    console = Console(stderr=True)
    raise_on_termination()
    try:
        with Live(console=console, refresh_per_second=4, transient=False) as live:
            return run(lambda progress: live.update(progress.line()))
    except Interrupted as exc:
        console.print(f"[red]{what} stopped:[/red] {exc}; every service was stopped")
        raise typer.Exit(128 + exc.signum) from exc
    except (StackError, ValueError, *errors) as exc:
        console.print(f"[red]{what} failed:[/red] {exc}")
        raise typer.Exit(1) from exc
