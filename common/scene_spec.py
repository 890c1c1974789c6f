"""SceneSpec: the simulator's input, a room a user may also write by hand (docs/conventions.md).

JSON: ``{"version": 1, "name", "floor": [[x, y], ...], "wall_height", "objects": [{"id",
"category", "cad_id" or "mesh" (a path), "translation": [3], "rotation": [w, x, y, z],
"scale": [3], "parent": id | "floor"}], "robot_start": {"x", "y", "yaw"}}``. World frame,
metres, z up, floor at z = 0; ``translation`` is the world position of the model's canonical
origin (its bounding-box centre); ``yaw`` in radians.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

SPEC_VERSION = 1


@dataclass
class SpecObject:
    """One object of a room."""

    id: str
    """Unique within the room."""
    category: str
    translation: np.ndarray
    """World position of the canonical origin (m), (3,)."""
    rotation: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    """Quaternion (w, x, y, z)."""
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    """Multiplies the canonical extents, (3,)."""
    cad_id: str | None = None
    """Catalog model id (exactly one of cad_id and mesh)."""
    mesh: str | None = None
    """Path to a mesh file in the canonical frame (relative paths: to the spec file)."""
    parent: str = "floor"
    """Id of the object it stands on, or "floor"."""


@dataclass
class RobotStart:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0


@dataclass
class SceneSpec:
    """A room: floor polygon, wall height, objects, robot start."""

    name: str
    floor: np.ndarray
    """Floor polygon (N, 2), counter-clockwise, metres."""
    wall_height: float = 2.6
    objects: list[SpecObject] = field(default_factory=list)
    robot_start: RobotStart = field(default_factory=RobotStart)
    version: int = SPEC_VERSION

    def object(self, object_id: str) -> SpecObject:
        """The object with this id (KeyError if absent)."""
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(object_id)

    def moved(self, yaw: float, offset_xy: np.ndarray) -> SceneSpec:
        """The same room turned by ``yaw`` (rad) about the world's z axis, then shifted by
        ``offset_xy`` (2,): every object, the floor and the robot's start (z stays: the floor is at 0)."""
        cosine, sine = math.cos(yaw), math.sin(yaw)
        turn = np.array([[cosine, -sine], [sine, cosine]])
        offset = np.asarray(offset_xy, dtype=np.float64).reshape(2)
        half = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])  # (w, x, y, z) about z

        def times(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # Hamilton product, (w, x, y, z)
            return np.array([a[0] * b[0] - a[1:] @ b[1:], *(a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:]))])

        objects = [replace(obj, translation=np.array([*(turn @ obj.translation[:2] + offset), obj.translation[2]]),
                           rotation=times(half, obj.rotation)) for obj in self.objects]
        start = turn @ [self.robot_start.x, self.robot_start.y] + offset
        return replace(self, floor=self.floor @ turn.T + offset, objects=objects,
                       robot_start=RobotStart(x=float(start[0]), y=float(start[1]), yaw=self.robot_start.yaw + yaw))

    def to_dict(self) -> dict[str, Any]:
        objects = []
        for obj in self.objects:
            entry = {"id": obj.id, "category": obj.category,
                     "translation": [float(v) for v in obj.translation],
                     "rotation": [float(v) for v in obj.rotation],
                     "scale": [float(v) for v in obj.scale], "parent": obj.parent}
            entry.update({"cad_id": obj.cad_id} if obj.cad_id is not None else {"mesh": obj.mesh})
            objects.append(entry)
        return {"version": self.version, "name": self.name,
                "floor": [[float(x), float(y)] for x, y in self.floor],
                "wall_height": float(self.wall_height), "objects": objects,
                "robot_start": {"x": self.robot_start.x, "y": self.robot_start.y,
                                "yaw": self.robot_start.yaw}}

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_dict(cls, data: dict[str, Any], base_dir: Path | None = None) -> SceneSpec:
        """Parse and validate; raises ValueError naming the offending entry."""
        if not isinstance(data, dict):
            raise ValueError(f"SceneSpec: expected a JSON object, got {type(data).__name__}")
        if data.get("version") != SPEC_VERSION:
            raise ValueError(f"SceneSpec: version {SPEC_VERSION} expected, got {data.get('version')!r}")
        floor = _vectors(data.get("floor"), 2, "floor")
        if len(floor) < 3:
            raise ValueError(f"SceneSpec.floor: a polygon needs >= 3 vertices, got {len(floor)}")
        objects, seen = [], set()
        for i, raw in enumerate(data.get("objects", [])):
            where = f"SceneSpec.objects[{i}]"
            if not isinstance(raw, dict):
                raise ValueError(f"{where}: expected an object")
            object_id = str(raw.get("id", ""))
            if not object_id or object_id in seen:
                raise ValueError(f"{where}: id missing or duplicated ({object_id!r})")
            seen.add(object_id)
            cad_id, mesh = raw.get("cad_id"), raw.get("mesh")
            if (cad_id is None) == (mesh is None):
                raise ValueError(f"{where}: give exactly one of cad_id and mesh")
            if not isinstance(cad_id if mesh is None else mesh, str):
                raise ValueError(f"{where}: cad_id or mesh must be a string, got {cad_id if mesh is None else mesh!r}")
            if mesh is not None and base_dir is not None and not Path(mesh).is_absolute():
                mesh = str((base_dir / mesh).resolve())
            rotation = _vector(raw.get("rotation", [1, 0, 0, 0]), 4, f"{where}.rotation")
            if np.linalg.norm(rotation) < 1e-9:
                raise ValueError(f"{where}.rotation: zero quaternion")
            scale = _vector(raw.get("scale", [1, 1, 1]), 3, f"{where}.scale")
            if np.any(scale <= 0):
                raise ValueError(f"{where}.scale: must be positive, got {scale.tolist()}")
            objects.append(SpecObject(
                id=object_id, category=str(raw.get("category", "")),
                translation=_vector(raw.get("translation"), 3, f"{where}.translation"),
                rotation=rotation / np.linalg.norm(rotation), scale=scale,
                cad_id=cad_id, mesh=mesh, parent=str(raw.get("parent", "floor"))))
        for obj in objects:
            if obj.parent != "floor" and obj.parent not in seen:
                raise ValueError(f"SceneSpec: {obj.id} stands on unknown parent {obj.parent!r}")
        start = data.get("robot_start", {})
        if not isinstance(start, dict):
            raise ValueError(f"SceneSpec.robot_start: expected {{x, y, yaw}}, got {start!r}")
        robot = RobotStart(*(_number(start.get(k, 0.0), f"robot_start.{k}") for k in ("x", "y", "yaw")))
        height = _number(data.get("wall_height", 2.6), "wall_height")
        if height <= 0:
            raise ValueError(f"SceneSpec.wall_height: must be positive, got {height}")
        return cls(name=str(data.get("name", "room")), floor=floor, wall_height=height,
                   objects=objects, robot_start=robot)

    @classmethod
    def load(cls, path: str | Path) -> SceneSpec:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read SceneSpec {path}: {exc}") from exc
        return cls.from_dict(data, base_dir=path.parent)


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"SceneSpec.{where}: expected a finite number, got {value!r}")
    return float(value)


def _vector(value: Any, size: int, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise ValueError(f"{where}: expected {size} numbers, got {value!r}")
    return np.array([_number(v, where) for v in value])


def _vectors(value: Any, size: int, where: str) -> np.ndarray:
    if not isinstance(value, list):
        raise ValueError(f"SceneSpec.{where}: expected a list of [x, y], got {value!r}")
    return np.array([_vector(v, size, f"SceneSpec.{where}") for v in value]).reshape(-1, size)
