"""Aligning a catalog model to an OBB: the yaw hypotheses and the 9-DoF placement (paper §4.4).

A model fitted to a box keeps the box centre and height axis; what the box alone leaves open is
which of the box's horizontal axes is the model's front. With ``front_known`` the box's −y side
is the front (one hypothesis); otherwise the model may face any of the four sides — quarter
turn k puts the model's x-axis along the box's axis at yaw k·90° — minus the turns the model's
rotational symmetry makes equivalent. For an odd turn the box's width and depth swap roles, so the
per-axis scale changes with the turn.

Frames: a box-frame point p (m) becomes, under turn k, the model-axes point Rz(k·90°)ᵀ p; divided by
the box extents seen in model axes it lies in the unit cube, where the model's canonical points
divided by its extents lie too. The placement maps canonical x to the world as
R · (scale ⊙ x) + translation (docs/conventions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.geometry import matrix_to_quat, yaw_matrix
from common.obb import OBB

QUARTER_TURN_RAD = np.pi / 2
"""One yaw hypothesis step."""

_DISTINCT_TURNS = {"none": 4, "c2": 2, "c4": 1, "inf": 1}
"""Quarter turns that give different placements, per model symmetry (common.catalog.SYMMETRIES)."""


def quarter_turns(symmetry: str, front_known: bool) -> tuple[int, ...]:
    """Turns k (yaw k·90° of the model in the box frame) worth trying for a model of ``symmetry``."""
    if symmetry not in _DISTINCT_TURNS:
        raise ValueError(f"symmetry: expected one of {tuple(_DISTINCT_TURNS)}, got {symmetry!r}")
    return (0,) if front_known else tuple(range(_DISTINCT_TURNS[symmetry]))


def turn_matrix(turn: int) -> np.ndarray:
    """Rotation (3, 3) about z by ``turn`` quarter turns, with exact zeros and ones."""
    return np.round(yaw_matrix(turn * QUARTER_TURN_RAD))


def extents_in_model_axes(box_extents: np.ndarray, turn: int) -> np.ndarray:
    """Box extents (3,) (m) along the model's axes under ``turn``: width and depth swap on odd turns."""
    box_extents = np.asarray(box_extents, dtype=np.float64)
    if box_extents.shape[-1:] != (3,):
        raise ValueError(f"box_extents: expected (..., 3), got {box_extents.shape}")
    return box_extents[..., [1, 0, 2]] if turn % 2 else box_extents


def unit_points_in_model_axes(unit_box_points: np.ndarray, turn: int) -> np.ndarray:
    """Unit-cube points (N, 3) of the box frame expressed in the model's axes under ``turn``."""
    unit_box_points = np.asarray(unit_box_points, dtype=np.float64)
    if unit_box_points.ndim != 2 or unit_box_points.shape[1] != 3:
        raise ValueError(f"unit_box_points: expected (N, 3), got {unit_box_points.shape}")
    return unit_box_points @ turn_matrix(turn)


@dataclass
class Placement:
    """A catalog model placed in the world (docs/conventions.md)."""

    translation: np.ndarray
    """World position (3,) of the model's canonical origin, metres."""
    rotation: np.ndarray
    """Rotation matrix (3, 3), canonical to world."""
    scale: np.ndarray
    """Per-axis factors (3,) on the canonical extents."""

    def world_points(self, canonical_points: np.ndarray) -> np.ndarray:
        """Canonical points (N, 3) mapped to the world: R · (scale ⊙ x) + t."""
        canonical_points = np.asarray(canonical_points, dtype=np.float64)
        if canonical_points.ndim != 2 or canonical_points.shape[1] != 3:
            raise ValueError(f"canonical_points: expected (N, 3), got {canonical_points.shape}")
        return (canonical_points * self.scale) @ self.rotation.T + self.translation

    def box(self, model_extents: np.ndarray, front_known: bool) -> OBB:
        """The box the placed model fills: its centre, rotation and scaled extents."""
        return OBB(center=np.asarray(self.translation, dtype=np.float64), rotation=matrix_to_quat(self.rotation),
                   extents=np.asarray(model_extents, dtype=np.float64) * self.scale, front_known=front_known)


def box_placement(obb: OBB, model_extents: np.ndarray, turn: int) -> Placement:
    """The placement that fits a model of ``model_extents`` (3,) (m) exactly into ``obb`` under ``turn``."""
    model_extents = np.asarray(model_extents, dtype=np.float64)
    if model_extents.shape != (3,) or np.any(model_extents <= 0):
        raise ValueError(f"model_extents: expected 3 positive lengths, got {model_extents}")
    return Placement(translation=np.asarray(obb.center, dtype=np.float64).copy(),
                     rotation=obb.matrix @ turn_matrix(turn),
                     scale=extents_in_model_axes(obb.extents, turn) / model_extents)
