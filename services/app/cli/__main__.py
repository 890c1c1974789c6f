"""``python -m services.app.cli`` = the ``recompose`` command (what the launcher spawns)."""

from services.app.cli import main

main()
