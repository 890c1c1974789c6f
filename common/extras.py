"""Which optional part of the install (a pip extra) each third-party module comes with.

A robot computer installs ``recompose[robot]`` and has no torch or pybullet; the workstation
installs ``recompose[workstation]``. A command checks up front that its extra is installed
(:func:`require`: a look-up of module specs, nothing is imported), and a module that is still
missing later is explained by :func:`missing_extra`; both name the extra to install.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from functools import wraps
from typing import TypeVar

EXTRA_OF_MODULE: dict[str, str] = {
    "open3d": "robot", "cv2": "robot", "shapely": "robot", "rosbags": "robot",
    "trimesh": "mesh", "manifold3d": "mesh", "rtree": "mesh", "networkx": "mesh", "mapbox_earcut": "mesh",
    "torch": "workstation", "mcap": "workstation", "matplotlib": "workstation", "PIL": "workstation",
    "onnxruntime": "workstation", "onnx": "workstation",
    "pybullet": "sim", "fcl": "sim",
}
"""Top-level module -> the smallest extra that installs it."""

INCLUDES: dict[str, tuple[str, ...]] = {
    "robot": ("robot",), "mesh": ("mesh",), "workstation": ("robot", "mesh", "workstation"),
    "sim": ("robot", "mesh", "sim"), "train": ("robot", "mesh", "workstation", "sim"),
    "all": ("robot", "mesh", "workstation", "sim"),
}
"""Extra -> the module groups it installs (as pyproject.toml's extras nest)."""

F = TypeVar("F", bound=Callable)


class MissingExtra(ImportError):
    """A command needs an extra this installation lacks."""


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def require(extra: str, what: str) -> None:
    """Raise :class:`MissingExtra` if a module of ``extra`` is not installed (``what`` needs it)."""
    groups = INCLUDES[extra]
    missing = sorted(module for module, group in EXTRA_OF_MODULE.items() if group in groups and not _installed(module))
    if missing:
        raise MissingExtra(f"{what} needs the [{extra}] extra, and {', '.join(missing)} "
                           f"{'is' if len(missing) == 1 else 'are'} not installed. "
                           f"Install it with: pip install 'recompose[{extra}]'")


def needs(extra: str, what: str) -> Callable[[F], F]:
    """Decorate a command so it first checks :func:`require` (its signature and help stay)."""
    def decorate(command: F) -> F:
        @wraps(command)
        def checked(*args, **kwargs):
            require(extra, what)
            return command(*args, **kwargs)
        return checked  # type: ignore[return-value]
    return decorate


def missing_extra(error: ModuleNotFoundError, what: str) -> MissingExtra | None:
    """The :class:`MissingExtra` explaining ``error``, raised while running ``what``; None when the
    missing module is none of the extras'."""
    module = (error.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(module)
    if extra is None:
        return None
    return MissingExtra(f"{what} needs the [{extra}] extra: module {module!r} is not installed. "
                        f"Install it with: pip install 'recompose[{extra}]'")
