"""Training batches for the retrieval networks from pose-dataset scans (paper §4.4).

The scans are those of :mod:`sim.datasets.pose` (partial clouds of catalog objects in generated
rooms, with the complete model's GT box and CAD id). A :class:`ScanSet` holds them in their GT
box frames; :func:`make_batch` turns rows of it into network inputs the way inference sees
them — points in the unit cube of a box — with the box perturbed as a pose estimate would be
(centre, yaw and extents noise) and, for symmetric models, turned by a random symmetry, so the
scan encoder learns what the symmetry makes equivalent. The decoder's target is the complete
model's occupancy in that same perturbed box, computed from the model's canonical surface
samples, so target and input always agree. :func:`wrong_turns` and :func:`turned_inputs` give the
same scans under a yaw hypothesis that is wrong for their model, the negatives that teach the
scan embedding which way the model faces.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from common.geometry import quat_to_matrix
from services.retrieval.model_bank import ModelBank
from services.retrieval.networks import unit_cube_occupancy

SYMMETRY_TURNS = {"none": (0,), "c2": (0, 2), "c4": (0, 1, 2, 3), "inf": (0, 1, 2, 3)}
"""Quarter turns that map a model of each symmetry onto itself."""


@dataclass
class AugmentConfig:
    """How training boxes are perturbed (like the pose estimates retrieval gets)."""

    center_noise: float = 0.03
    """Standard deviation of the box-centre shift, per axis, as a share of the extents."""
    yaw_noise_rad: float = float(np.radians(4.0))
    """Standard deviation of the box yaw error, radians."""
    extents_log_noise: float = 0.05
    """Standard deviation of the log extents error, per axis."""


@dataclass
class ScanSet:
    """Partial scans in their GT box frames (S scans of up to P points)."""

    local_points: np.ndarray
    """(S, P, 3) float32, GT box frame (m); rows past ``n_points`` are padding."""
    n_points: np.ndarray
    """(S,) valid rows per scan."""
    extents: np.ndarray
    """(S, 3) GT box extents, metres."""
    model: np.ndarray
    """(S,) bank index of the scanned model."""
    room_seed: np.ndarray
    """(S,) room each scan comes from (held-out subsets split by room)."""

    def __len__(self) -> int:
        return len(self.model)

    def subset(self, rows: np.ndarray) -> ScanSet:
        return ScanSet(self.local_points[rows], self.n_points[rows], self.extents[rows], self.model[rows],
                       self.room_seed[rows])

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], bank: ModelBank, max_points: int,
                    rng: np.random.Generator) -> ScanSet:
        """Scans from pose-shard arrays (sim.datasets.pose), at most ``max_points`` (a random subset) each.

        Scans of models not in ``bank`` (another catalog) raise ValueError.
        """
        unknown = sorted(set(arrays["cad_id"].tolist()) - set(bank.ids))
        if unknown:
            raise ValueError(f"scans of models the catalog does not hold: {unknown[:5]}")
        count = len(arrays["cad_id"])
        width = min(max_points, arrays["points"].shape[1])
        local = np.zeros((count, width, 3), np.float32)
        n_points = np.minimum(arrays["n_points"], width).astype(np.int64)
        rotations = quat_to_matrix(arrays["obb_rotation"])
        for row in range(count):
            valid = arrays["points"][row, :arrays["n_points"][row]]
            chosen = rng.choice(len(valid), n_points[row], replace=False) if len(valid) > width else slice(None)
            local[row, :n_points[row]] = (valid[chosen] - arrays["obb_center"][row]) @ rotations[row]
        index = {model_id: i for i, model_id in enumerate(bank.ids)}
        return cls(local_points=local, n_points=n_points, extents=np.asarray(arrays["obb_extents"], np.float64),
                   model=np.array([index[m] for m in arrays["cad_id"].tolist()], np.int64),
                   room_seed=np.asarray(arrays["room_seed"], np.int64))

    @classmethod
    def from_dataset(cls, root: Path, bank: ModelBank, max_points: int, seed: int = 0) -> ScanSet:
        """Every completed shard of the pose dataset at ``root``."""
        from sim.datasets.shards import iter_shards

        rng = np.random.default_rng(seed)
        parts = [cls.from_arrays(arrays, bank, max_points, rng) for arrays in iter_shards(root)]
        if not parts:
            raise ValueError(f"{root}: the dataset has no completed shard yet")
        return cls.concatenate(parts)

    @classmethod
    def concatenate(cls, parts: list[ScanSet]) -> ScanSet:
        width = max(p.local_points.shape[1] for p in parts)
        padded = [np.pad(p.local_points, ((0, 0), (0, width - p.local_points.shape[1]), (0, 0))) for p in parts]
        return cls(np.concatenate(padded), *(np.concatenate([getattr(p, name) for p in parts])
                                              for name in ("n_points", "extents", "model", "room_seed")))


@dataclass
class Batch:
    """Network inputs and targets of B scans."""

    unit_points: torch.Tensor
    """(B, N, 3) scan points in the (perturbed) box's unit cube."""
    log_extents: torch.Tensor
    """(B, 3) log of the (perturbed) box extents in metres."""
    target_occupancy: torch.Tensor
    """(B, R³) complete occupancy of the scanned model in that box."""
    model: torch.Tensor
    """(B,) bank index of the scanned model."""


def _yaw_matrices(yaw: torch.Tensor) -> torch.Tensor:
    cos, sin, zero, one = torch.cos(yaw), torch.sin(yaw), torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([torch.stack([cos, -sin, zero], -1), torch.stack([sin, cos, zero], -1),
                        torch.stack([zero, zero, one], -1)], -2)


def wrong_turns(models: np.ndarray, bank: ModelBank, generator: torch.Generator) -> torch.Tensor:
    """(B,) a random quarter turn that does *not* map each model onto itself; 0 where every turn does."""
    options = [[turn for turn in range(1, 4) if turn not in SYMMETRY_TURNS[bank.symmetries[m]]] for m in models]
    return torch.tensor([choice[int(torch.randint(len(choice), (1,), generator=generator))] if choice else 0
                         for choice in options])


def turned_inputs(unit_points: torch.Tensor, log_extents: torch.Tensor, turns: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit points (B, N, 3) and log extents (B, 3) seen in the model axes of ``turns`` (B,) quarter
    turns (as :func:`alignment.unit_points_in_model_axes` does)."""
    frames = torch.round(_yaw_matrices(turns.float() * (np.pi / 2)))
    swapped = torch.where((turns % 2 == 1)[:, None], log_extents[:, [1, 0, 2]], log_extents)
    return torch.bmm(unit_points, frames), swapped


def make_batch(scans: ScanSet, rows: np.ndarray, bank: ModelBank, n_points: int, resolution: int,
               generator: torch.Generator, augment: AugmentConfig | None) -> Batch:
    """Inputs and targets of ``scans`` rows; ``augment`` None keeps the GT box (evaluation)."""
    rows = np.asarray(rows, dtype=np.int64)
    count = len(rows)
    valid = torch.from_numpy(scans.n_points[rows]).float()
    chosen = (torch.rand(count, n_points, generator=generator) * valid[:, None]).long()
    points = torch.gather(torch.from_numpy(scans.local_points[rows]), 1, chosen[..., None].expand(-1, -1, 3))
    models = scans.model[rows]
    gt_extents = torch.from_numpy(scans.extents[rows]).float()
    canonical = torch.from_numpy(bank.surface_points[models])
    complete = canonical * (gt_extents / torch.from_numpy(bank.extents[models]).float())[:, None, :]
    yaw, shift, extents = torch.zeros(count), torch.zeros(count, 3), gt_extents
    if augment is not None:
        turns = torch.tensor([SYMMETRY_TURNS[bank.symmetries[m]][int(torch.randint(
            len(SYMMETRY_TURNS[bank.symmetries[m]]), (1,), generator=generator))] for m in models])
        yaw = turns * (np.pi / 2) + torch.randn(count, generator=generator) * augment.yaw_noise_rad
        shift = torch.randn(count, 3, generator=generator) * augment.center_noise * gt_extents
        swapped = torch.where((turns % 2 == 1)[:, None], gt_extents[:, [1, 0, 2]], gt_extents)
        extents = swapped * torch.exp(torch.randn(count, 3, generator=generator) * augment.extents_log_noise)
    frame = _yaw_matrices(yaw)

    def in_unit_cube(local: torch.Tensor) -> torch.Tensor:
        return torch.bmm(local - shift[:, None, :], frame) / extents[:, None, :]

    return Batch(unit_points=in_unit_cube(points), log_extents=torch.log(extents),
                 target_occupancy=unit_cube_occupancy(in_unit_cube(complete), resolution),
                 model=torch.from_numpy(models))
