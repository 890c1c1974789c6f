"""``recompose dataset build pose|scene|segmentation`` and ``recompose dataset info``: training data from the simulator.

``recompose dataset build pose|scene|segmentation --out DIR --n N`` (seeded, resumable, sharded);
``--split test`` builds held-out data from test-split rooms; ``--catalog`` picks a catalog
directory (used as built when it holds one, else the default catalog is built there). The shard
formats are documented in :mod:`sim.datasets.pose` and :mod:`sim.datasets.scene`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

dataset_app = typer.Typer(no_args_is_help=True, help="Training data from the simulator.")


@dataset_app.command("build")
def build(kind: Annotated[str, typer.Argument(help="pose, scene or segmentation")],
          out: Annotated[Path, typer.Option(help="Dataset directory (resumed if it holds this dataset).")],
          n: Annotated[int, typer.Option(help="Number of samples (pose: object scans, scene: room graphs, segmentation: frames).")],
          seed: Annotated[int, typer.Option(help="Dataset seed; the same seed gives the same shards.")] = 0,
          split: Annotated[str, typer.Option(help="Catalog variants and rooms: train or test.")] = "train",
          shard_size: Annotated[int | None, typer.Option(help="Samples per shard (default: pose 256, scene 64, segmentation 256).")] = None,
          catalog: Annotated[Path | None, typer.Option(help="Catalog cache directory.")] = None,
          progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True) -> None:
    """Build (or resume) a KIND dataset of N samples into OUT."""
    from sim.catalog import open_catalog
    from sim.datasets.build import KINDS, build_dataset
    from sim.datasets.shards import DatasetMismatch

    if kind not in KINDS:
        raise typer.BadParameter(f"KIND must be one of {', '.join(sorted(KINDS))}, got {kind!r}")
    if split not in ("train", "test"):
        raise typer.BadParameter(f"--split must be train or test, got {split!r}")
    if n < 1 or (shard_size is not None and shard_size < 1):
        raise typer.BadParameter("--n and --shard-size must be >= 1")
    models = open_catalog(catalog)
    try:
        manifest = build_dataset(kind, out, n, catalog=models, seed=seed, split=split, shard_size=shard_size,
                                 progress=progress)
    except DatasetMismatch as exc:
        raise typer.BadParameter(str(exc)) from exc
    built = sum(entry["samples"] for entry in manifest["shards"] if entry["index"] < manifest["n_shards"])
    typer.echo(f"{kind} dataset: {built} samples in {manifest['n_shards']} shards -> {out}")


@dataset_app.command("info")
def info(root: Annotated[Path, typer.Argument(help="Dataset directory.")],
         as_json: Annotated[bool, typer.Option("--json", help="Print the manifest as JSON.")] = False) -> None:
    """Summarise the dataset at ROOT (kind, split, samples done, build rate)."""
    from sim.datasets.shards import read_manifest

    try:
        manifest = read_manifest(root)
    except FileNotFoundError as exc:
        raise typer.BadParameter(f"no dataset manifest in {root}") from exc
    if as_json:
        typer.echo(json.dumps(manifest))
        return
    shards = [entry for entry in manifest["shards"] if entry["index"] < manifest["n_shards"]]
    done = sum(entry["samples"] for entry in shards)
    seconds = sum(entry["build_s"] for entry in shards)
    rate = f", {done / seconds:.2f} samples/s" if seconds else ""
    parameters = manifest["parameters"]
    typer.echo(f"{manifest['kind']} ({parameters['split']}, seed {parameters['seed']}): {done}/{manifest['n']} "
               f"samples, {len(shards)}/{manifest['n_shards']} shards{rate}; "
               f"{'complete' if manifest['complete'] else 'in progress or stopped'}")


def register(app: typer.Typer) -> None:
    app.add_typer(dataset_app, name="dataset")
