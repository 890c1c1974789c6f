"""Serving the pose network: partial clouds -> amodal OBBs + shape features (paper §4.2).

The last step of Fig. 4: the AABB A predicted in the canonical frame is rotated back by R^T and
un-normalised into the world-frame OBB O (docs/conventions.md: its rotation is R^T, so x is the width, y
the depth with the front toward -y, and the corners come in the fixed order of ``common.obb``;
``front_known`` is true since the network predicts the facing). Inference is deterministic: eval
mode, seeded input sampling, no randomness in the network.

This module imports torch only when a network is loaded or run (the perception worker imports it
through the preset registry). Weights files (``services/perception/weights/pose*.pt``) are plain
dicts, loadable with ``torch.load(weights_only=True)``: format, version, the network and input
configs, the state dict, the catalog hash trained on, and the training record (MODEL_CARD.md).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from common.catalog import installed_hash
from common.geometry import matrix_to_quat
from common.obb import OBB
from common.rpc_messages import ObjectScan, PoseResult
from common.weights_file import check_catalog
from services.perception.pose.input import NormalisedScan, PoseInputConfig, normalise_scan

if TYPE_CHECKING:
    from services.perception.pose.net import PoseNet

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
"""Where the shipped weights live."""
SHIPPED_POSE_WEIGHTS = WEIGHTS_DIR / "pose.pt"
"""Weights of the "learned" preset (Eq. 2 weighted chamfer)."""
PLAIN_CHAMFER_WEIGHTS = WEIGHTS_DIR / "pose_plain_chamfer.pt"
"""Weights of the "no-pose-weight" preset (plain chamfer, the paper's w/o-Pose ablation)."""

log = logging.getLogger("services.perception")

WEIGHTS_FORMAT = "recompose-pose-weights"
WEIGHTS_VERSION = 1


def obb_from_prediction(rotation: np.ndarray, box_center: np.ndarray, box_size: np.ndarray,
                        scan: NormalisedScan) -> OBB:
    """World OBB of a canonical AABB (centre, size (3,), normalised) under R (3, 3) of ``scan``.

    R maps the scan's local frame into the canonical one, so the box's rotation in the world is
    frame R^T.
    """
    rotation = np.asarray(rotation, dtype=np.float64)
    if rotation.shape != (3, 3) or np.shape(box_center) != (3,) or np.shape(box_size) != (3,):
        raise ValueError(f"expected (3, 3), (3,), (3,), got {rotation.shape}, {np.shape(box_center)}, {np.shape(box_size)}")
    object_rotation = scan.frame @ rotation.T
    center = scan.centre + scan.scale * (object_rotation @ np.asarray(box_center, dtype=np.float64))
    return OBB(center=center, rotation=matrix_to_quat(object_rotation),
               extents=scan.scale * np.asarray(box_size, dtype=np.float64), front_known=True)


def save_weights(path: Path, model: PoseNet, input_config: PoseInputConfig, catalog_hash: str,
                 record: dict[str, Any]) -> None:
    """Write a weights file atomically (the training record: data, time, held-out metrics...)."""
    import torch

    payload = {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "net": asdict(model.config),
               "input": asdict(input_config), "catalog_hash": catalog_hash, "record": record,
               "state_dict": {name: value.detach().cpu().clone() for name, value in model.state_dict().items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    torch.save(payload, partial)
    partial.replace(path)


def read_weights(path: Path) -> dict[str, Any]:
    """The dict of a weights file (ValueError if it is not one)."""
    import torch

    payload = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        raise ValueError(f"{path}: not a {WEIGHTS_FORMAT} file")
    if payload.get("version") != WEIGHTS_VERSION:
        raise ValueError(f"{path}: expected weights version {WEIGHTS_VERSION}, got {payload.get('version')!r}")
    return payload


def _config(cls, values: dict[str, Any]):
    return cls(**{name: tuple(value) if isinstance(value, list) else value for name, value in values.items()})


class LearnedPose:
    """The pose network as a perception preset: object scans -> PoseResults (OBB + feature f)."""

    def __init__(self, model: PoseNet, input_config: PoseInputConfig, catalog_hash: str = "",
                 device: str = "cpu", max_batch: int = 32):
        if model.config.n_points != input_config.n_points:
            raise ValueError(f"network expects {model.config.n_points} points, input gives {input_config.n_points}")
        self.model = model.to(device).eval()
        self.input_config, self.catalog_hash, self.device, self.max_batch = input_config, catalog_hash, device, max_batch

    @classmethod
    def load(cls, path: Path, device: str = "cpu") -> LearnedPose:
        from services.perception.pose.net import PoseNet, PoseNetConfig

        payload = read_weights(path)
        model = PoseNet(_config(PoseNetConfig, payload["net"]))
        model.load_state_dict(payload["state_dict"])
        return cls(model, _config(PoseInputConfig, payload["input"]), str(payload["catalog_hash"]), device)

    @classmethod
    def from_config(cls, config: Any, device: str, weights: Path | None = None) -> LearnedPose:
        """The preset builder (``services.perception.presets``): ``weights`` or the shipped ones.

        ``config`` is a PerceptionConfig: the weights' catalog hash is checked against the
        installed catalog's (its ``catalog_dir``; a warning, or CatalogMismatch if ``strict_catalog``).
        """
        weights = weights if weights is not None else SHIPPED_POSE_WEIGHTS
        estimator = cls.load(weights, device)
        check_catalog(weights, estimator.catalog_hash, installed_hash(config.catalog_dir), config.strict_catalog, log)
        return estimator

    def estimate(self, scans: Sequence[ObjectScan], floor_z: float) -> list[PoseResult]:
        """One result per scan (its cloud N >= 1 points, world frame, metres), in order, with its id."""
        import torch

        normalised = [normalise_scan(scan.points, floor_z, self.input_config) for scan in scans]
        results: list[PoseResult] = []
        for start in range(0, len(normalised), self.max_batch):
            chunk = normalised[start:start + self.max_batch]
            points = torch.as_tensor(np.stack([s.points for s in chunk]), device=self.device)
            floor = torch.as_tensor(np.array([s.floor_height for s in chunk], np.float32), device=self.device)
            with torch.inference_mode():
                output = self.model(points, floor)
            rotation, center, size = (t.double().cpu().numpy() for t in (output.rotation, output.box_center, output.box_size))
            feature = output.feature.float().cpu().numpy()
            results += [PoseResult(id=scans[start + i].id, obb=obb_from_prediction(rotation[i], center[i], size[i], scan),
                                   feature=feature[i]) for i, scan in enumerate(chunk)]
        return results
