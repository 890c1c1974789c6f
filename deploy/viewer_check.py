"""Screenshots of rerun's web viewer in headless Chromium, and a check of what they show.

Run by ``deploy/check-viewers.sh`` (not part of the test suite: it needs Chromium and minutes of
software rendering). Given a demo's output directory (``scan.rrd`` and ``recomposition.json``), it
serves the recording to rerun's web viewer on loopback and drives Chromium over the DevTools
protocol on a pipe (``deploy/headless_chromium.py``), WebGL through SwiftShader. Two screenshots:

- the viewer as a user sees it (the viewer's own layout), saved where ``--png`` says;
- a check view: only the layout and the placed models, from a fixed eye, on a plain background.
  For every object of ``recomposition.json`` the eye's projection (rerun's: 55° vertical field of
  view, centred on the view) of its box, less what boxes nearer the eye cover, must hold pixels of
  its category's hue, more of them than the view holds on average, or the check fails. An object
  hidden that way (less than a fifth of its box in sight) is reported as occluded and not judged;
  the check fails when more than half of the objects are.
"""

from __future__ import annotations

import argparse
import colorsys
import json
import sys
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from headless_chromium import Chromium, hue_mask, polygon_mask
from PIL import Image
from rerun.chunk import RrdReader

from common.geometry import quat_to_matrix
from common.obb import obb_corners
from services.app.launcher import free_port
from services.app.viewer.entities import FLOOR, MODELS, WALLS
from services.app.viewer.sinks import APPLICATION, layout
from services.recorder.exports import category_colour

WINDOW = (1600, 900)
"""Browser viewport, CSS pixels (device scale 1)."""
BACKGROUND = (16, 24, 32)
"""The check view's plain background colour, so the view's rectangle can be found in the screenshot."""
FOV_Y_RAD = np.radians(55.0)
"""rerun's default vertical field of view of a 3D view's eye (re_view_spatial eye.rs, DEFAULT_FOV_Y)."""


def served(recording_path: Path, blueprint: rrb.Blueprint) -> tuple[rr.RecordingStream, str]:
    """The recording's chunks re-sent to a new recording served to rerun's web viewer with
    ``blueprint``, and the viewer's URL."""
    from urllib.parse import quote

    recording = rr.RecordingStream(APPLICATION)
    server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=free_port())
    recording.set_sinks(server, default_blueprint=blueprint)
    rr.send_chunks(RrdReader(recording_path).stream(), recording=recording)
    recording.flush()
    web_port = free_port()
    rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=server.uri)
    return recording, f"http://127.0.0.1:{web_port}/?url={quote(server.uri, safe='')}"


def shot(recording_path: Path, blueprint: rrb.Blueprint, log_path: Path, timeout_s: float) -> np.ndarray:
    recording, url = served(recording_path, blueprint)
    browser = Chromium(url, log_path, WINDOW)
    try:
        return browser.settled(timeout_s)
    finally:
        browser.close()
        recording.disconnect()


def eye_for(objects: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Eye position and look target: above the objects' centroid, looking down at 60° from the south."""
    centres = np.array([o["translation"] for o in objects], dtype=float)
    target = centres.mean(axis=0)
    spread = float(np.ptp(centres[:, :2], axis=0).max()) + 1.0
    distance = spread / (2 * np.tan(FOV_Y_RAD / 2)) * 1.3
    return target + distance * np.array([0.0, -np.cos(np.radians(60)), np.sin(np.radians(60))]), target


def check_view(position: np.ndarray, target: np.ndarray) -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Spatial3DView(origin="world", contents=[f"+ {MODELS}/**", f"+ {FLOOR}", f"+ {WALLS}"], titlebar=False,
                          background=[*BACKGROUND, 255], line_grid=rrb.LineGrid3D(visible=False),
                          eye_controls=rrb.EyeControls3D(position=position, look_target=target, eye_up=[0, 0, 1])),
        collapse_panels=True)


def project(points: np.ndarray, position: np.ndarray, target: np.ndarray,
            rect: tuple[int, int, int, int]) -> np.ndarray:
    """Pixel (u, v) of world points (N, 3) through rerun's eye at ``position`` looking at ``target``
    (z up), into the view rectangle (left, top, right, bottom)."""
    forward = (target - position) / np.linalg.norm(target - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    relative = np.asarray(points, dtype=float) - position
    depth = relative @ forward
    left, top, width, height = rect[0], rect[1], rect[2] - rect[0], rect[3] - rect[1]
    focal = 1.0 / np.tan(FOV_Y_RAD / 2)
    x_ndc = (relative @ right) / depth * focal / (width / height)
    y_ndc = (relative @ up) / depth * focal
    return np.stack([left + width / 2 * (1 + x_ndc), top + height / 2 * (1 - y_ndc)], axis=1)


def view_rect(image: np.ndarray) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) of the check view: the bounding box of its background colour."""
    plain = np.all(np.abs(image.astype(int) - BACKGROUND) <= 3, axis=2)
    rows, columns = np.nonzero(plain)
    if rows.size == 0:
        raise RuntimeError("the check view's background is nowhere in the screenshot: the viewer did not render")
    return int(columns.min()), int(rows.min()), int(columns.max()) + 1, int(rows.max()) + 1


def check_colours(image: np.ndarray, objects: list[dict], extents: dict[str, np.ndarray], position: np.ndarray,
                  target: np.ndarray) -> list[str]:
    """One failure line per object whose category hue does not show where its box projects."""
    rect = view_rect(image)
    failures = [f"{o['category']} #{o['id']} ({o['cad_id']} is not in the catalog)" for o in objects
                if o["cad_id"] not in extents]
    placed = [o for o in objects if o["cad_id"] in extents]
    masks, depths = [], []
    for obj in placed:
        box = extents[obj["cad_id"]] * np.asarray(obj["scale"])
        corners = obb_corners(np.asarray(obj["translation"]), quat_to_matrix(np.asarray(obj["rotation"])), box)
        masks.append(polygon_mask(image.shape[:2], project(corners, position, target, rect)))
        depths.append(float(np.linalg.norm(np.asarray(obj["translation"]) - position)))
    occluded = 0
    for obj, inside, depth in zip(placed, masks, depths, strict=True):
        nearer = [mask for mask, other in zip(masks, depths, strict=True) if other < depth]
        visible = inside & ~np.logical_or.reduce(nearer) if nearer else inside
        hue = colorsys.rgb_to_hsv(*(category_colour(obj["category"])[:3] / 255))[0]
        matching = hue_mask(image, hue)
        overall = matching[rect[1]:rect[3], rect[0]:rect[2]].mean()
        if visible.sum() < max(0.2 * inside.sum(), 100):
            verdict, share = "occluded (not judged)", 0.0
            occluded += 1
        else:
            share = matching[visible].mean()
            verdict = "ok" if share > max(2 * overall, 0.03) else "MISSING"
            if verdict != "ok":
                failures.append(f"{obj['category']} #{obj['id']}")
        print(f"  {obj['category']:>10} #{obj['id']:<3} {visible.sum():6d} of {inside.sum():6d} px in sight, "
              f"{100 * share:5.1f} % its hue (view {100 * overall:4.1f} %): {verdict}")
    if occluded > len(placed) / 2:
        failures.append(f"{occluded} of {len(placed)} objects hidden behind others: the check view saw too little")
    return failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a demo's output directory (scan.rrd, recomposition.json)")
    parser.add_argument("--png", type=Path, help="where to save the screenshot of the viewer's own layout")
    parser.add_argument("--catalog", type=Path, help="catalog root (default: the cache dir)")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds to wait for each page to settle")
    arguments = parser.parse_args()
    from common.catalog import Catalog

    recording_path = arguments.out / "scan.rrd"
    objects = json.loads((arguments.out / "recomposition.json").read_text())["objects"]
    if not objects:
        print("the recomposition places no object: nothing to check")
        return 1
    catalog = Catalog.load(arguments.catalog)
    extents = {o["cad_id"]: np.asarray(catalog.get(o["cad_id"]).extents) for o in objects
               if o["cad_id"] in {m.id for m in catalog.models}}
    if arguments.png is not None:
        print("screenshot of the viewer's layout ...")
        image = shot(recording_path, layout(), arguments.out / "chromium-layout.log", arguments.timeout)
        arguments.png.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(image).quantize(256).save(arguments.png, optimize=True)  # a palette: a third of the bytes
        print(f"  saved {arguments.png}")
    position, target = eye_for(objects)
    print("screenshot of the check view ...")
    image = shot(recording_path, check_view(position, target), arguments.out / "chromium-check.log", arguments.timeout)
    Image.fromarray(image).save(arguments.out / "viewer-check.png")
    failures = check_colours(image, objects, extents, position, target)
    if failures:
        print(f"category colours missing where their poses project: {', '.join(failures)} "
              f"(see {arguments.out / 'viewer-check.png'})")
        return 1
    print(f"every placed model in sight shows its category colour where its pose projects ({len(objects)} objects)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
