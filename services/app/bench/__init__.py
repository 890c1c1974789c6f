"""Performance benchmarks behind ``recompose bench NAME``: one module per benchmark.

Each module exposes ``run(quick: bool = False) -> dict[str, float | int | str]`` returning its
figures; the CLI prints ``{"bench": NAME, "figures": {...}}``. Registered by name here so the
CLI imports only the benchmark asked for (each may pull in torch or open3d).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

BENCHES: dict[str, str] = {
    "transport": "services.app.bench.transport",
    "soak": "services.app.bench.soak",
    "sim": "services.app.bench.sim",
    "planner": "services.app.bench.planner",
    "perception": "services.app.bench.perception",
    "fusion": "services.app.bench.fusion",
    "retrieval": "services.app.bench.retrieval",
    "segmentation": "services.app.bench.segmentation",
    "robot": "services.app.bench.robot",
    "localisation": "services.app.bench.localisation",
}
"""Benchmark name -> module path."""


def bench_runner(name: str) -> Callable[..., dict]:
    """The ``run`` function of benchmark ``name`` (KeyError lists the known names)."""
    if name not in BENCHES:
        raise KeyError(f"unknown benchmark {name!r}; known: {', '.join(sorted(BENCHES))}")
    return importlib.import_module(BENCHES[name]).run
