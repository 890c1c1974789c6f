"""``recompose train pose|rgcn|retrieval``: training on simulated data (DESIGN §5).

Each command trains one network from dataset shards (``recompose dataset build``), seeded and
resumable from its checkpoint directory, with a progress bar, and writes the weights and their
model card (by default into the package, where the services load them from).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from common.paths import train_dir

train_app = typer.Typer(no_args_is_help=True, help="Train the networks on simulated data.")

# Options the commands declare alike (typer copies the option of an alias for each use).
SeedOption = Annotated[int, typer.Option(help="Seed of initialisation, batches and augmentation.")]
ThreadsOption = Annotated[int, typer.Option(help="torch CPU threads, at most 2 (1 is faster on cores other jobs keep busy).")]
NiceOption = Annotated[int, typer.Option("--nice", help="Added to the process niceness.")]


@train_app.command("retrieval")
def retrieval(
    data: Annotated[list[Path], typer.Option("--data", help="Pose dataset(s) of train-split scans.")],
    test_data: Annotated[list[Path] | None, typer.Option("--test-data", help="Pose dataset(s) of test-split scans (held-out figures).")] = None,
    catalog_root: Annotated[Path | None, typer.Option("--catalog", help="Catalog directory (default: the cache directory).")] = None,
    out: Annotated[Path | None, typer.Option(help="Weights file (default: the package's shipped weights).")] = None,
    checkpoints: Annotated[Path | None, typer.Option(help="Checkpoint directory (resumed when it holds one).")] = None,
    steps: Annotated[int, typer.Option(help="Optimiser steps.")] = 2500,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
    niceness: NiceOption = 10,
    fresh: Annotated[bool, typer.Option(help="Start over, discarding the checkpoint.")] = False,
) -> None:
    """Train the retrieval networks (paper §4.4, Fig. 7): scan/CAD encoders and occupancy decoder."""
    import numpy as np

    from common.catalog import Catalog
    from services.retrieval.model_bank import ModelBank
    from services.retrieval.training import CHECKPOINT_FILE, TrainConfig, export, train
    from services.retrieval.training_data import ScanSet
    from services.retrieval.weights import SHIPPED_WEIGHTS

    os.nice(niceness)
    checkpoint_dir = checkpoints or train_dir("retrieval")
    if fresh and (checkpoint_dir / CHECKPOINT_FILE).is_file():
        (checkpoint_dir / CHECKPOINT_FILE).unlink()
    catalog = Catalog.load(catalog_root)
    bank = ModelBank.load_or_compute(catalog)
    config = TrainConfig(steps=steps, seed=seed)
    scans = ScanSet.concatenate([ScanSet.from_dataset(root, bank, config.max_points_loaded, seed) for root in data])
    test_scans = (ScanSet.concatenate([ScanSet.from_dataset(root, bank, config.max_points_loaded, seed)
                                       for root in test_data]) if test_data else None)
    typer.echo(f"training on {len(scans)} scans of {len(np.unique(scans.model))} models "
               f"(catalog {catalog.hash}); checkpoints in {checkpoint_dir}")
    result = train(scans, bank, config, checkpoint_dir, test_scans=test_scans, threads=threads)
    weights = out or SHIPPED_WEIGHTS
    described = {"train": [str(p) for p in data], "train_scans": len(scans),
                 "test": [str(p) for p in test_data or []], "test_scans": len(test_scans) if test_scans else 0}
    metadata = export(result, config, bank, weights, described)
    typer.echo(f"weights {weights} ({metadata['steps']} steps, {metadata['train_s'] / 60:.1f} min); "
               f"held-out {metadata['held_out']}; test split {metadata['test_split']}")


@train_app.command("rgcn")
def rgcn(
    data: Annotated[Path | None, typer.Option(help="Scene-graph dataset of train-split rooms (default: $RECOMPOSE_DATA/scene_train).")] = None,
    held_out: Annotated[Path | None, typer.Option(help="Scene-graph dataset of test-split rooms (default: $RECOMPOSE_DATA/scene_test).")] = None,
    out: Annotated[Path | None, typer.Option(help="Weights file (default: the package's shipped weights).")] = None,
    checkpoints: Annotated[Path | None, typer.Option(help="Checkpoint directory.")] = None,
    steps: Annotated[int, typer.Option(help="Optimiser steps.")] = 1500,
    max_rooms: Annotated[int | None, typer.Option(help="Use at most this many training rooms.")] = None,
    budget_min: Annotated[float, typer.Option(help="Training time budget, minutes.")] = 50.0,
    seed: Annotated[int, typer.Option(help="Seed of initialisation, sample bank and batches.")] = 0,
    threads: Annotated[int, typer.Option(help="torch CPU threads (at most 2 on shared machines).")] = 1,
    niceness: NiceOption = 10,
    resume: Annotated[bool, typer.Option(help="Continue from the checkpoint directory's checkpoint.")] = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Train the relation-guided graph network (paper §4.3, Fig. 5) on noisy scene graphs."""
    from rich.console import Console
    from rich.progress import Progress

    from common.progress import progress_columns
    from services.perception.rgcn.training.train import RGCNTrainConfig, train_rgcn

    os.nice(niceness)
    config = RGCNTrainConfig(steps=steps, max_rooms=max_rooms, budget_s=budget_min * 60, seed=seed, threads=threads,
                             work_dir=checkpoints or train_dir("rgcn"))
    for name, value in (("data_dir", data), ("held_out_dir", held_out), ("weights", out)):
        if value is not None:
            setattr(config, name, value)
    console = Console(stderr=True)
    with Progress(*progress_columns("train rgcn", "status"), console=console, disable=not progress) as bar:
        task = bar.add_task("", total=steps, status="")

        def report(step: int, total: int, figures: dict[str, float]) -> None:
            held = f"  held-out PA {figures['held_out_pa']:.3f}" if "held_out_pa" in figures else ""
            bar.update(task, completed=step, status=f"loss {figures['loss']:.4f}{held}")

        record = train_rgcn(config, resume=resume, report=report, on_status=console.print)
    before, after, classical = record["held_out_before"], record["held_out_after"], record["held_out_classical"]
    typer.echo(f"weights {config.weights} ({record['steps']} steps, {record['train_time_s'] / 60:.1f} min, "
               f"{record['train_rooms']} rooms); held-out PA {before['pa']:.3f} -> {after['pa']:.3f} "
               f"(classical {classical['pa']:.3f})")


@train_app.command("pose")
def pose(
    data: Annotated[Path | None, typer.Option(help="Pose dataset of train-split scans (default: $RECOMPOSE_DATA/pose_train).")] = None,
    val: Annotated[Path | None, typer.Option(help="Pose dataset of test-split scans for held-out figures (default: $RECOMPOSE_DATA/pose_test when built).")] = None,
    out: Annotated[Path | None, typer.Option(help="Weights file (default: the package's pose.pt, or pose_plain_chamfer.pt).")] = None,
    plain_chamfer: Annotated[bool, typer.Option(help="Plain chamfer instead of Eq. 2 (the no-pose-weight ablation).")] = False,
    steps: Annotated[int, typer.Option(help="Optimiser steps.")] = 2000,
    budget_min: Annotated[float, typer.Option(help="Training time budget, minutes (resumed runs count their earlier time).")] = 60.0,
    resume: Annotated[bool, typer.Option(help="Continue from the checkpoint in --work.")] = False,
    work: Annotated[Path | None, typer.Option(help="Checkpoint directory (default: $RECOMPOSE_CACHE/train/pose[_plain_chamfer]).")] = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
    niceness: NiceOption = 10,
    progress: Annotated[bool, typer.Option(help="Show a progress bar (else one log line per evaluation).")] = True,
) -> None:
    """Train the amodal object-pose network (paper §4.2, Fig. 4, Eq. 1)."""
    from dataclasses import replace

    from services.perception.pose.infer import PLAIN_CHAMFER_WEIGHTS, SHIPPED_POSE_WEIGHTS
    from services.perception.pose.training.losses import PoseLossConfig
    from services.perception.pose.training.train import PoseTrainConfig, train_pose

    os.nice(niceness)
    variant = "pose_plain_chamfer" if plain_chamfer else "pose"
    defaults = PoseTrainConfig()
    config = replace(defaults, data_dir=data or defaults.data_dir, val_dir=val or defaults.val_dir,
                     weights=out or (PLAIN_CHAMFER_WEIGHTS if plain_chamfer else SHIPPED_POSE_WEIGHTS),
                     work_dir=work or train_dir(variant), cache_dir=train_dir("pose_prepared"),
                     steps=steps, budget_s=budget_min * 60, seed=seed, threads=threads,
                     loss=PoseLossConfig(pose_weighted_chamfer=not plain_chamfer))
    if not (config.data_dir / "manifest.json").is_file():
        raise typer.BadParameter(f"no pose dataset at {config.data_dir}; build one with "
                                 f"`recompose dataset build pose --out {config.data_dir} --n 20000`")
    typer.echo(f"training {variant} on {config.data_dir} (held out: {config.val_dir}); checkpoints in {config.work_dir}")
    record = _run_with_progress(lambda report, on_data: train_pose(config, resume, report, on_data), progress,
                                config.eval_every)
    metrics = record["held_out_metrics"]
    typer.echo(f"weights {config.weights}: {record['steps']} steps, {record['train_time_s'] / 60:.1f} min; held-out "
               f"IoU {metrics['mean_iou']:.3f}, rotation error {metrics['rot_err_deg_mean']:.1f}° mean, "
               f"{metrics['rot_err_deg_median']:.1f}° median")


def _run_with_progress(train, progress: bool, eval_every: int):
    """Run ``train(report, on_data)`` under a rich progress bar, or with a log line per evaluation."""
    if not progress:
        def report(step: int, total: int, figures: dict[str, float]) -> None:
            if step % eval_every == 0 or step == total:
                typer.echo(f"step {step}/{total} " + " ".join(f"{k}={v:.4g}" for k, v in figures.items()), err=True)

        return train(report, lambda done, total: None)
    from rich.progress import Progress

    from common.progress import progress_columns

    with Progress(*progress_columns("{task.description}", "figures")) as bar:
        data_task = bar.add_task("preparing shards", total=None, figures="")
        train_task = bar.add_task("training", total=None, figures="", visible=False)

        def on_data(done: int, total: int) -> None:
            bar.update(data_task, completed=done, total=total)

        def report(step: int, total: int, figures: dict[str, float]) -> None:
            shown = [f"loss {figures['loss']:.3f}", f"IoU {figures['iou']:.2f}"]
            if "held_out_mean_iou" in figures:
                shown += [f"held-out IoU {figures['held_out_mean_iou']:.3f}",
                          f"rot {figures['held_out_rot_err_deg_mean']:.1f}°"]
            bar.update(train_task, completed=step, total=total, visible=True, figures=" ".join(shown))

        return train(report, on_data)


def register(app: typer.Typer) -> None:
    app.add_typer(train_app, name="train")
