"""``recompose train pose|rgcn|retrieval|segmentation``: training the networks on simulated data.

The commands speak one vocabulary: ``--data`` (training data) and ``--held-out`` (held-out
data for the figures); ``--run-dir`` (the run directory, default
``$RECOMPOSE_CACHE/train/<network>/<--name>``, the name ``default``); ``--steps``, ``--seed``,
``--threads``, ``--nice``; ``--resume/--fresh`` (a run resumes from its directory's checkpoint when
there is one, else starts over); ``--progress/--no-progress``; and ``--install``. Options only
one network has (``--plain-chamfer``, ``--max-rooms``, ``--catalog``, ``--budget-min``) come
with them.

A run keeps in its run directory the settings it ran with (``config.json``), its log
(``train.log``), its checkpoint, and at the end the weights and their model card, named as the
package ships them (:mod:`common.training_runs`). The shipped files change only with
``--install``, which copies the weights and the card over them, each atomically. While a run
goes, a bar and a line per status and held-out evaluation go to stderr; the closing summary goes
to stdout; the log gets every line.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from common.paths import datasets_dir, train_dir
from common.progress import TrainingProgress
from common.training_runs import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    LOG_FILE,
    CheckpointMismatch,
    discard_run,
    write_config,
)

train_app = typer.Typer(no_args_is_help=True, help=(
    "Train the networks on simulated data. Each run keeps its config, log, checkpoint, weights and model card "
    "in its run directory; only --install replaces the weights the package ships."))

# Options the commands declare alike (typer copies the option of an alias for each use).
RunDirOption = Annotated[Path | None, typer.Option(
    "--run-dir", help=f"Run directory: {CONFIG_FILE}, {LOG_FILE}, {CHECKPOINT_FILE}, the weights and the model card "
    "(default: $RECOMPOSE_CACHE/train/NETWORK/NAME).", show_default=False)]
NameOption = Annotated[str, typer.Option("--name", help="Run name: the last part of the default run directory.")]
StepsOption = Annotated[int, typer.Option(
    "--steps", min=1, help="Optimiser steps (a resumed run goes on up to this many).")]
SeedOption = Annotated[int, typer.Option(
    "--seed", help="Seed of the initialisation, the batches and the augmentation.")]
ThreadsOption = Annotated[int, typer.Option(
    "--threads", min=1, help="torch CPU threads; at most 2 on a shared machine (1 is often faster on busy cores).")]
NiceOption = Annotated[int, typer.Option("--nice", help="Added to the process niceness.")]
ResumeOption = Annotated[bool, typer.Option(
    "--resume/--fresh", help="Resume from the run directory's checkpoint when it holds one, or start over, "
    "discarding what an earlier run left there.")]
ProgressOption = Annotated[bool, typer.Option(
    "--progress/--no-progress", help="Show a progress bar on stderr (the status and figure lines show either way).")]
InstallOption = Annotated[bool, typer.Option(
    "--install", help="Also copy the finished weights and model card over the ones the package ships "
    "(which the services load).")]
InstallDirOption = Annotated[Path | None, typer.Option(
    "--install-dir", hidden=True, help="Where --install copies to (default: the package's weights directory).")]
BudgetOption = Annotated[float, typer.Option(
    "--budget-min", help="Training time budget, minutes (a resumed run counts its earlier time).")]


def _require_dataset(root: Path, kind: str, option: str, samples: int, split: str = "train") -> None:
    """A usage error naming the command that builds the dataset, unless ``root`` holds one."""
    if not (Path(root) / "manifest.json").is_file():
        split_option = " --split test" if split == "test" else ""
        raise typer.BadParameter(f"no {kind} dataset at {root}; build one with "
                                 f"`recompose dataset build {kind} --out {root} --n {samples}{split_option}`",
                                 param_hint=f"'{option}'")


@contextmanager
def _training_run(network: str, run_dir: Path, resume: bool, outputs: Sequence[str], settings: dict[str, Any],
                  summarise: Callable[[dict[str, float]], str], show_bar: bool) -> Iterator[TrainingProgress]:
    """Open a run in ``run_dir``: start over unless resuming, record the settings, show and log the progress.

    ``outputs`` name the weights and the card the run writes there. A checkpoint of another run
    becomes a usage error, and the run directory's config stays that of its checkpoint.
    """
    discarded = [] if resume else discard_run(run_dir, outputs)
    config_path = run_dir / CONFIG_FILE
    earlier_config = config_path.read_text() if config_path.is_file() else None
    write_config(run_dir, {"network": network, **settings})
    with TrainingProgress(f"train {network}", run_dir / LOG_FILE, summarise, show_bar) as progress:
        if discarded:
            progress.status(f"started over: removed {', '.join(path.name for path in discarded)}")
        checkpoint = run_dir / CHECKPOINT_FILE
        progress.status(f"{network} run in {run_dir}: "
                        + (f"resuming from {checkpoint.name}" if resume and checkpoint.is_file() else "from scratch"))
        try:
            yield progress
        except CheckpointMismatch as exc:
            if earlier_config is not None:
                config_path.write_text(earlier_config)
            raise typer.BadParameter(str(exc), param_hint="'--run-dir'") from exc


def _installed(run: TrainingProgress, paths: Sequence[Path]) -> None:
    run.result(f"installed {', '.join(str(path) for path in paths)}")


@train_app.command("pose")
def pose(
    data: Annotated[Path | None, typer.Option(
        help="Pose dataset of train-split scans (default: $RECOMPOSE_DATA/pose_train).", show_default=False)] = None,
    held_out: Annotated[Path | None, typer.Option(
        help="Pose dataset of test-split scans for the held-out figures (default: $RECOMPOSE_DATA/pose_test when "
        "built, else the last training samples are held out).", show_default=False)] = None,
    plain_chamfer: Annotated[bool, typer.Option(
        "--plain-chamfer",
        help="Plain chamfer instead of Eq. 2: the no-pose-weight ablation, pose_plain_chamfer.pt.")] = False,
    run_dir: RunDirOption = None,
    name: NameOption = "default",
    steps: StepsOption = 2000,
    budget_min: BudgetOption = 60.0,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
    niceness: NiceOption = 10,
    resume: ResumeOption = True,
    progress: ProgressOption = True,
    install: InstallOption = False,
    install_dir: InstallDirOption = None,
) -> None:
    """Train the amodal object-pose network (paper §4.2, Fig. 4, Eq. 1).

    The run directory gets config.json, train.log, checkpoint.pt, the weights pose.pt (pose_plain_chamfer.pt
    with --plain-chamfer) and MODEL_CARD.md; --install copies the weights into the package and rewrites its card.
    """
    from dataclasses import asdict, replace

    from common.training_runs import install as install_files
    from services.perception.pose.infer import WEIGHTS_DIR
    from services.perception.pose.training.losses import PoseLossConfig
    from services.perception.pose.training.model_card import CARD_FILE, write_model_card
    from services.perception.pose.training.train import PoseTrainConfig, train_pose

    os.nice(niceness)
    config = PoseTrainConfig(steps=steps, budget_s=budget_min * 60, seed=seed, threads=threads,
                             loss=PoseLossConfig(pose_weighted_chamfer=not plain_chamfer))
    config = replace(config, data_dir=data or config.data_dir, held_out_dir=held_out or config.held_out_dir,
                     run_dir=run_dir or train_dir(config.variant) / name)
    _require_dataset(config.data_dir, "pose", "--data", 20000)
    if held_out is not None:
        _require_dataset(held_out, "pose", "--held-out", 2000, split="test")
    has_held_out = (config.held_out_dir / "manifest.json").is_file()
    with _training_run(config.variant, config.run_dir, resume, (config.weights.name, CARD_FILE),
                       {"config": asdict(config)}, _pose_figures, progress) as run:
        run.status(f"data {config.data_dir}; held out: "
                   + (str(config.held_out_dir) if has_held_out else "the last training samples"))
        record = train_pose(config, resume, run, run.data)
        metrics = record["held_out_metrics"]
        run.result(f"weights {config.weights}: {record['steps']} steps, {record['train_time_s'] / 60:.1f} min; "
                   f"held-out IoU {metrics['mean_iou']:.3f}, rotation error {metrics['rot_err_deg_mean']:.1f}° mean, "
                   f"{metrics['rot_err_deg_median']:.1f}° median")
        if install:
            target = install_dir or WEIGHTS_DIR
            _installed(run, [*install_files([config.weights], target), write_model_card(target)])


def _pose_figures(figures: dict[str, float]) -> str:
    shown = [f"loss {figures['loss']:.3f}", f"IoU {figures['iou']:.2f}"]
    if "held_out_mean_iou" in figures:
        shown += [f"held-out IoU {figures['held_out_mean_iou']:.3f}",
                  f"rot {figures['held_out_rot_err_deg_mean']:.1f}°"]
    return " ".join(shown)


@train_app.command("rgcn")
def rgcn(
    data: Annotated[Path | None, typer.Option(
        help="Scene-graph dataset of train-split rooms (default: $RECOMPOSE_DATA/scene_train).",
        show_default=False)] = None,
    held_out: Annotated[Path | None, typer.Option(
        help="Scene-graph dataset of test-split rooms for the held-out figures (default: $RECOMPOSE_DATA/scene_test).",
        show_default=False)] = None,
    max_rooms: Annotated[int | None, typer.Option(help="Use at most this many training rooms.")] = None,
    run_dir: RunDirOption = None,
    name: NameOption = "default",
    steps: StepsOption = 1500,
    budget_min: BudgetOption = 50.0,
    seed: SeedOption = 0,
    threads: ThreadsOption = 1,
    niceness: NiceOption = 10,
    resume: ResumeOption = True,
    progress: ProgressOption = True,
    install: InstallOption = False,
    install_dir: InstallDirOption = None,
) -> None:
    """Train the relation-guided graph network (paper §4.3, Fig. 5) on noisy scene graphs.

    The run directory gets config.json, train.log, checkpoint.pt, the weights rgcn.pt and RGCN_MODEL_CARD.md;
    --install copies the last two over the package's.
    """
    from dataclasses import asdict, replace

    from common.training_runs import install as install_files
    from services.perception.rgcn.infer import SHIPPED_RGCN_WEIGHTS
    from services.perception.rgcn.training.model_card import MODEL_CARD_NAME
    from services.perception.rgcn.training.train import RGCNTrainConfig, train_rgcn

    os.nice(niceness)
    config = RGCNTrainConfig(steps=steps, max_rooms=max_rooms, budget_s=budget_min * 60, seed=seed, threads=threads)
    config = replace(config, data_dir=data or config.data_dir, held_out_dir=held_out or config.held_out_dir,
                     run_dir=run_dir or train_dir("rgcn") / name)
    _require_dataset(config.data_dir, "scene", "--data", 640)
    _require_dataset(config.held_out_dir, "scene", "--held-out", 64, split="test")
    card = config.run_dir / MODEL_CARD_NAME
    with _training_run("rgcn", config.run_dir, resume, (config.weights.name, card.name), {"config": asdict(config)},
                       _rgcn_figures, progress) as run:
        run.status(f"data {config.data_dir}; held out: {config.held_out_dir}")
        record = train_rgcn(config, resume, run)
        before, after, classical = record["held_out_before"], record["held_out_after"], record["held_out_classical"]
        run.result(f"weights {config.weights}: {record['steps']} steps, {record['train_time_s'] / 60:.1f} min, "
                   f"{record['train_rooms']} rooms; held-out PA {before['pa']:.3f} -> {after['pa']:.3f} "
                   f"(classical {classical['pa']:.3f})")
        if install:
            _installed(run, install_files([config.weights, card], install_dir or SHIPPED_RGCN_WEIGHTS.parent))


def _rgcn_figures(figures: dict[str, float]) -> str:
    held = f"  held-out PA {figures['held_out_pa']:.3f}" if "held_out_pa" in figures else ""
    return f"loss {figures['loss']:.4f}{held}"


@train_app.command("retrieval")
def retrieval(
    data: Annotated[list[Path] | None, typer.Option(
        metavar="<path>", help="Pose dataset of train-split scans, repeatable (default: $RECOMPOSE_DATA/pose_train).",
        show_default=False)] = None,
    held_out: Annotated[list[Path] | None, typer.Option(
        metavar="<path>", help="Pose dataset of test-split scans for the test-split figures, repeatable (default: "
        "$RECOMPOSE_DATA/pose_test when built); the progress figures are of training rooms kept out of training.",
        show_default=False)] = None,
    catalog_root: Annotated[Path | None, typer.Option(
        "--catalog", help="Catalog directory (default: $RECOMPOSE_CATALOG or the cache's).",
        show_default=False)] = None,
    run_dir: RunDirOption = None,
    name: NameOption = "default",
    steps: StepsOption = 2500,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
    niceness: NiceOption = 10,
    resume: ResumeOption = True,
    progress: ProgressOption = True,
    install: InstallOption = False,
    install_dir: InstallDirOption = None,
) -> None:
    """Train the retrieval networks (paper §4.4, Fig. 7): scan and CAD encoders and the occupancy decoder.

    The run directory gets config.json, train.log, checkpoint.pt, the weights retrieval.pt and MODEL_CARD.md;
    --install copies the last two over the package's.
    """
    import numpy as np

    from common.catalog import Catalog, CatalogNotFound
    from common.training_runs import install as install_files
    from services.retrieval.model_bank import ModelBank
    from services.retrieval.training import CARD_FILE, TrainConfig, export, figures_text, train
    from services.retrieval.training_data import ScanSet
    from services.retrieval.weights import SHIPPED_WEIGHTS

    os.nice(niceness)
    data = data or [datasets_dir() / "pose_train"]
    for root in data:
        _require_dataset(root, "pose", "--data", 20000)
    for root in held_out or []:
        _require_dataset(root, "pose", "--held-out", 2000, split="test")
    if held_out is None:
        default_held_out = datasets_dir() / "pose_test"
        held_out = [default_held_out] if (default_held_out / "manifest.json").is_file() else []
    try:
        catalog = Catalog.load(catalog_root)
    except CatalogNotFound as exc:
        raise typer.BadParameter(str(exc), param_hint="'--catalog'") from exc
    config = TrainConfig(steps=steps, seed=seed)
    directory = run_dir or train_dir("retrieval") / name
    weights = directory / SHIPPED_WEIGHTS.name
    settings = {"data": data, "held_out": held_out, "catalog": catalog.root, "catalog_hash": catalog.hash,
                "threads": threads, "config": config.to_json()}
    with _training_run("retrieval", directory, resume, (weights.name, CARD_FILE), settings, _retrieval_figures,
                       progress) as run:
        bank = ModelBank.load_or_compute(catalog)

        def scans_of(roots: list[Path]) -> ScanSet:
            return ScanSet.concatenate([ScanSet.from_dataset(root, bank, config.max_points_loaded, seed)
                                        for root in roots])

        scans = scans_of(data)
        test_scans = scans_of(held_out) if held_out else None
        run.status(f"data: {len(scans)} scans of {len(np.unique(scans.model))} models (catalog {catalog.hash}); "
                   f"test split: {f'{len(test_scans)} scans' if test_scans else 'none'}")
        result = train(scans, bank, config, directory, test_scans=test_scans, threads=threads, resume=resume,
                       report=run)
        described = {"train": [str(p) for p in data], "train_scans": len(scans),
                     "test": [str(p) for p in held_out], "test_scans": len(test_scans) if test_scans else 0}
        metadata = export(result, config, bank, weights, described)
        run.result(f"weights {weights}: {metadata['steps']} steps, {metadata['train_s'] / 60:.1f} min; "
                   f"held-out rooms: {figures_text(metadata['held_out'])}; "
                   f"test split: {figures_text(metadata['test_split'])}")
        if install:
            _installed(run, install_files([weights, directory / CARD_FILE], install_dir or SHIPPED_WEIGHTS.parent))


def _retrieval_figures(figures: dict[str, float]) -> str:
    shown = [f"loss {figures['loss']:.3f}"]
    if "held_out_top1_category" in figures:
        shown += [f"held-out top-1 cat {figures['held_out_top1_category']:.3f}",
                  f"model {figures['held_out_top1_model']:.3f}", f"turn {figures['held_out_turn']:.3f}",
                  f"occ IoU {figures['held_out_occupancy_iou']:.3f}"]
    return " ".join(shown)


def register(app: typer.Typer) -> None:
    app.add_typer(train_app, name="train")


@train_app.command("segmentation")
def segmentation(
    data: Annotated[Path | None, typer.Option(
        help="Segmentation dataset of train-split frames (default: $RECOMPOSE_DATA/segmentation_train).",
        show_default=False)] = None,
    held_out: Annotated[Path | None, typer.Option(
        help="Segmentation dataset of test-split frames for the held-out figures "
        "(default: $RECOMPOSE_DATA/segmentation_test).", show_default=False)] = None,
    run_dir: RunDirOption = None,
    name: NameOption = "default",
    steps: StepsOption = 8000,
    budget_min: BudgetOption = 240.0,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
    niceness: NiceOption = 10,
    resume: ResumeOption = True,
    progress: ProgressOption = True,
    install: InstallOption = False,
    install_dir: InstallDirOption = None,
) -> None:
    """Train the instance segmentation network (Panoptic-DeepLab heads on a light RGB-D CNN) from scratch.

    The run directory gets config.json, train.log, checkpoint.pt, the weights segmentation.pt and MODEL_CARD.md;
    --install copies both over the package's.
    """
    from dataclasses import asdict, replace

    from common.training_runs import install as install_files
    from services.segmentation.learned import WEIGHTS_DIR
    from services.segmentation.training.model_card import CARD_FILE, write_model_card
    from services.segmentation.training.train import SegmentationTrainConfig, train_segmentation

    os.nice(niceness)
    config = SegmentationTrainConfig(steps=steps, budget_s=budget_min * 60, seed=seed, threads=threads)
    config = replace(config, data_dir=data or config.data_dir, held_out_dir=held_out or config.held_out_dir,
                     run_dir=run_dir or train_dir("segmentation") / name)
    _require_dataset(config.data_dir, "segmentation", "--data", 12288)
    _require_dataset(config.held_out_dir, "segmentation", "--held-out", 512, split="test")
    with _training_run("segmentation", config.run_dir, resume, (config.weights.name, CARD_FILE),
                       {"config": asdict(config)}, _segmentation_figures, progress) as run:
        run.status(f"data {config.data_dir}; held out: {config.held_out_dir}")
        record = train_segmentation(config, resume, run)
        metrics = record["held_out_metrics"]
        run.result(f"weights {config.weights}: {record['steps']} steps, {record['train_time_s'] / 60:.1f} min; "
                   f"held-out AP50 {metrics['ap50']:.3f} (class-agnostic {metrics['ap50_agnostic']:.3f}), "
                   f"mIoU {metrics['miou']:.3f}")
        if install:
            target = install_dir or WEIGHTS_DIR
            _installed(run, [*install_files([config.weights], target), write_model_card(target)])


def _segmentation_figures(figures: dict[str, float]) -> str:
    held = (f"  held-out AP50 {figures['held_out_ap50']:.3f} mIoU {figures['held_out_miou']:.3f}"
            if "held_out_ap50" in figures else "")
    return f"loss {figures['loss']:.3f}{held}"
