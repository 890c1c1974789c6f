"""Run a Python module with some top-level packages made unimportable, as on a machine that lacks them.

``python tests/support/block_modules.py torch,pybullet -m MODULE ARGS...`` or ``... -c CODE``:
every import of a blocked package (or its submodules) raises ModuleNotFoundError, as it would
where the package is not installed.
"""

from __future__ import annotations

import importlib.abc
import runpy
import sys


class Blocker(importlib.abc.MetaPathFinder):
    """A meta-path finder that refuses the blocked top-level packages."""

    def __init__(self, blocked: set[str]) -> None:
        self.blocked = blocked

    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in self.blocked:
            raise ModuleNotFoundError(f"No module named {name!r} (blocked)", name=name)
        return None


def main() -> None:
    blocked, mode, target, *rest = sys.argv[1:]
    sys.meta_path.insert(0, Blocker(set(blocked.split(","))))
    sys.argv = [target, *rest]
    if mode == "-m":
        runpy.run_module(target, run_name="__main__", alter_sys=True)
    else:
        exec(compile(target, "<blocked>", "exec"), {"__name__": "__main__"})


if __name__ == "__main__":
    main()
