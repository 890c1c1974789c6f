"""Tests of services/fusion/layout.py: the regularisation steps by hand, and layouts of simulated
rectangle, L, T and U rooms (fully and partly seen) against their ground-truth floors."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

from common.messages import Layout
from services.fusion.layout import (
    BoundaryLine,
    GridLayers,
    LayoutConfig,
    dominant_orientation,
    enclose,
    estimate_layout,
    merge_bands,
    merge_parallel_edges,
)
from services.fusion.localisation import LocalisationConfig
from services.fusion.scene import FusionConfig, SceneFusion

L_ROOM = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 3.0], [3.5, 3.0], [3.5, 5.0], [0.0, 5.0]])

EXACT_POSES = FusionConfig(localisation=LocalisationConfig(enabled=False))
"""The room scans' poses are exact: what is tested here is not the registration (test_localisation.py)."""


def test_neighbouring_edges_within_two_degrees_merge():
    square = [[0, 0], [2, 0], [4, 0.05], [4, 4], [2, 4], [0, 4]]  # a 1.4° kink at (2, 0); none at (2, 4)
    np.testing.assert_allclose(merge_parallel_edges(np.array(square, float), math.radians(2)),
                               [[0, 0], [4, 0.05], [4, 4], [0, 4]])
    kinked = [[0, 0], [2, 0], [4, 0.2], [4, 4], [0, 4]]  # 5.7°: kept
    assert len(merge_parallel_edges(np.array(kinked, float), math.radians(2))) == 5


def test_dominant_orientation_is_led_by_long_edges():
    angle = math.radians(10)
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    corners = np.array([[0, 0], [4, 0], [4, 3], [0, 3]], float) @ rotation.T
    assert dominant_orientation(corners, np.roll(corners, -1, axis=0)) == pytest.approx(angle)
    jagged = np.vstack([corners, [[0.1, 0.1]]])
    assert dominant_orientation(jagged, np.roll(jagged, -1, axis=0)) == pytest.approx(angle, abs=math.radians(1))


def test_bands_between_close_parallel_lines_are_removed():
    lines = [BoundaryLine(0.0, 1.0, 3.0, 0), BoundaryLine(0.0, 1.2, 1.0, 0), BoundaryLine(0.0, 2.0, 1.0, 0),
             BoundaryLine(math.pi / 2, -1.0, 2.0, 1)]
    merged = merge_bands(lines, LayoutConfig(band_m=0.25))
    offsets = sorted(line.offset for line in merged if line.axis == 0)
    np.testing.assert_allclose(offsets, [1.05, 2.0])  # (1.0 * 3 + 1.2 * 1) / 4
    assert len(merged) == 3


def test_the_longest_lines_enclose_the_floor():
    # An L-shaped known region whose boundary has a 10 cm jog and a small bite out of a corner.
    region = Polygon(L_ROOM).difference(Polygon([[5.7, 0], [6, 0], [6, 0.3], [5.7, 0.3]]))
    lines = [BoundaryLine(0.0, 0.0, 6.0, 0), BoundaryLine(0.0, 3.0, 2.5, 0), BoundaryLine(0.0, 5.0, 3.5, 0),
             BoundaryLine(math.pi / 2, 0.0, 5.0, 1), BoundaryLine(math.pi / 2, -3.5, 2.0, 1),
             BoundaryLine(math.pi / 2, -6.0, 3.0, 1), BoundaryLine(0.0, 0.3, 0.3, 0)]  # the bite: too short
    floor = enclose(lines, region, LayoutConfig())
    assert floor.symmetric_difference(Polygon(L_ROOM)).area < 1e-9
    assert floor.exterior.is_ccw and len(floor.exterior.coords) == 7


def rasterised_layers(floor: np.ndarray, resolution: float = 0.05, seen: Polygon | None = None) -> GridLayers:
    """Grid layers of a room seen perfectly: the floor known, wall evidence on its boundary."""
    origin = floor.min(axis=0) - 0.5 - resolution / 2  # vertices on cell centres
    shape = tuple((np.ceil((floor.max(axis=0) - origin + 0.5) / resolution)).astype(int)[::-1])
    cells = np.round((floor - origin) / resolution - 0.5).astype(np.int32)
    known = np.zeros(shape, np.uint8)
    cv2.fillPoly(known, [cells], 1)
    walls = np.zeros(shape, np.uint8)
    cv2.polylines(walls, [cells], True, 1)
    if seen is not None:
        rows, cols = np.indices(shape)
        centres = origin + (np.stack([cols, rows], -1) + 0.5) * resolution
        inside = np.array([seen.contains(Point(c)) for c in centres.reshape(-1, 2)]).reshape(shape)
        known, walls = known * inside, walls * inside
    rows, cols = np.indices(shape)
    centroids = origin + (np.stack([cols, rows], -1) + 0.5) * resolution
    return GridLayers(known=known > 0, obstacle=walls > 0, structure=walls > 0, structure_centroid=centroids,
                      structure_top=np.where(walls > 0, 1.8, -np.inf).astype(np.float32), origin=origin,
                      resolution=resolution, floor_z=0.0)


def wall_errors_deg(layout: Layout, floor: np.ndarray) -> list[float]:
    """Angle (degrees) between each wall and the ground-truth floor edge it lies on."""
    edges = [LineString([floor[i], floor[(i + 1) % len(floor)]]) for i in range(len(floor))]
    errors = []
    for wall in layout.walls:
        middle = Point((wall.p0 + wall.p1) / 2)
        edge = min(edges, key=middle.distance)
        a, b = np.asarray(edge.coords)
        direction = (b - a) / np.linalg.norm(b - a)
        along = (wall.p1 - wall.p0) / np.linalg.norm(wall.p1 - wall.p0)
        errors.append(math.degrees(math.acos(min(abs(float(direction @ along)), 1.0))))
    return errors


def iou(a: Polygon, b: Polygon) -> float:
    return a.intersection(b).area / a.union(b).area


def test_a_perfectly_seen_l_room_gives_its_floor_and_walls():
    layout = estimate_layout(rasterised_layers(L_ROOM))
    floor = Polygon(layout.floor)
    assert iou(floor, Polygon(L_ROOM)) > 0.99 and len(layout.floor) == 6 and floor.exterior.is_ccw
    assert len(layout.walls) == 6 and max(wall_errors_deg(layout, L_ROOM)) < 0.5
    assert all(wall.height == LayoutConfig().wall_height_m for wall in layout.walls)  # 1.8 m seen < 2.5 m


def test_an_empty_grid_gives_an_empty_layout():
    layers = rasterised_layers(L_ROOM)
    layers.known[:] = False
    layout = estimate_layout(layers)
    assert layout.floor.shape == (0, 2) and layout.walls == []


def fuse(scan, views) -> Layout:
    fusion = SceneFusion(EXACT_POSES)
    for iteration in views:
        for message in scan.messages(scan.views[iteration]):
            fusion.integrate(message)
        state = fusion.finish_view(scan.view_done(iteration))
    return state.layout


@pytest.mark.parametrize("seed, family", [(0, "rectangle"), (1, "L"), (2, "T"), (3, "U")])
def test_layout_of_simulated_rooms_matches_the_ground_truth(room_scans, seed, family):
    scan = room_scans(seed)
    assert scan.spec.name.startswith(family)
    layout = fuse(scan, range(len(scan.views)))
    truth = scan.spec.floor
    assert iou(Polygon(layout.floor), Polygon(truth)) >= 0.9
    assert len(layout.walls) >= len(truth) - 1
    assert max(wall_errors_deg(layout, truth)) <= 2.0
    assert layout.floor_z == pytest.approx(0.0, abs=0.02)


def test_layout_of_a_partly_seen_room_stays_inside_it(room_scans):
    scan = room_scans(1)  # the L room; a third of its views
    views = range(len(scan.views) // 3)
    layout = fuse(scan, views)
    floor, truth = Polygon(layout.floor), Polygon(scan.spec.floor)
    assert floor.intersection(truth).area / floor.area >= 0.95
    assert 0.2 <= floor.area / truth.area <= 0.9
    assert layout.walls and max(wall_errors_deg(layout, scan.spec.floor)) <= 2.0
