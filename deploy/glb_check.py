"""scene.glb in a real glTF viewer: three.js's GLTFLoader in headless Chromium, and a check that it stands up.

Run by ``deploy/check-viewers.sh`` (not part of the test suite: it needs Chromium and npm). glTF
2.0 is y-up, and a viewer takes the file at its word: a scene exported z-up lies on its side in
every viewer. So the check reads what three.js made of the file, not what the exporter meant,
against the ``recomposition.json`` beside it (the room's z-up frame, turned to glTF's by
``services.recorder.exports.Z_UP_TO_Y_UP``):

(a) the floor is level: node ``floor`` is at most FLOOR_MAX_THICKNESS_M tall in three.js's y-up
    world and spans the floor polygon's footprint; every wall ``wall_<i>`` stands from the floor to
    its height;
(b) every object of recomposition.json is a node ``object_<id>``, inside its box at its pose and
    standing on or above the floor (or as far below it as the pose itself puts it: a note), with
    its category's material (name and colour);
(c) in two horizontal side views (along x and along y) with only that object shown, its
    category's hue shows, and lies where its box (catalog extents x scale at its pose) projects
    through three.js's camera.

``--z-up`` serves a copy of the file with its root's turn removed (the room left z-up) to show that
the check fails on a scene that does not stand up. Three.js (the npm package ``three``, pinned with
its registry integrity) is fetched into ``deploy/glb_viewer/vendor/`` (git-ignored), only the files
the loader needs.
"""

from __future__ import annotations

import argparse
import base64
import colorsys
import hashlib
import http.server
import json
import struct
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from headless_chromium import Chromium, hue_mask, polygon_mask
from PIL import Image
from scipy.ndimage import binary_dilation

from common.geometry import quat_to_matrix
from common.obb import obb_corners
from services.recorder.exports import ROOT_NODE, Z_UP_TO_Y_UP, category_colour

THREE_VERSION = "0.187.0"
"""The three.js release the page runs (npm package ``three``)."""
THREE_INTEGRITY = "sha512-Qiu7R+Cmh8CstZsY1uJOSWnVlfo7ZtNLV7mF8Jltk3LB3AtDu9cRZlcnRKkAk8Y4z6KKw35z7Y7Urd7jWY8etA=="
"""The npm registry's integrity of that release's tarball (``npm view three@0.187.0 dist.integrity``)."""
THREE_FILES = ("LICENSE", "build/three.module.js", "build/three.core.js", "examples/jsm/loaders/GLTFLoader.js",
               "examples/jsm/utils/BufferGeometryUtils.js", "examples/jsm/utils/SkeletonUtils.js")
"""What the page imports: three.js's module build and GLTFLoader with the two utilities it imports."""
PAGE_DIR = Path(__file__).resolve().parent / "glb_viewer"
"""The page (index.html) and, under vendor/three/, the fetched three.js files."""
WINDOW = (960, 640)
"""Browser viewport, CSS pixels (device scale 1)."""
FOV_Y_DEG = 40.0
"""Vertical field of view of both views, degrees."""
EYE_HEIGHT_M = 1.0
"""Height of the side view's eye above the floor; it looks horizontally, along the floor."""
OBLIQUE_ELEVATION_DEG = 50.0
"""How far above the horizon the oblique view (the picture for the docs) looks down from."""
OBLIQUE_AZIMUTH_DEG = 30.0
"""The oblique eye's bearing from the room's -y side towards its +x, degrees."""
FLOOR_MAX_THICKNESS_M = 0.05
"""The most the floor slab (2 cm) may measure along y: anything more and the floor is not level."""
TOLERANCE_M = 0.02
"""How far a wall's foot and top, the floor's footprint and an object's bounds may be from expected."""
COLOUR_TOLERANCE = 3
"""How far (per sRGB channel, of 255) a material's colour may be from its category's."""
MIN_PIXELS = 30
"""Fewest pixels of its hue an object must show in the side view when shown alone."""
MIN_INSIDE_SHARE = 0.9
"""Least share of those pixels that must lie in its expected box's projection."""
BOX_MARGIN_PX = 4
"""The projected box is grown by this many pixels for the anti-aliased rim."""


def vendored_three(vendor: Path = PAGE_DIR / "vendor" / "three") -> Path:
    """``vendor`` holding :data:`THREE_FILES` of three.js :data:`THREE_VERSION`, fetched with
    ``npm pack`` when missing or another version, the tarball checked against :data:`THREE_INTEGRITY`."""
    stamp = vendor / "VERSION"
    if stamp.exists() and stamp.read_text().strip() == THREE_VERSION and all((vendor / f).exists() for f in THREE_FILES):
        return vendor
    print(f"fetching three@{THREE_VERSION} from the npm registry ...")
    with tempfile.TemporaryDirectory() as download:
        subprocess.run(["npm", "pack", f"three@{THREE_VERSION}", "--pack-destination", download, "--silent"],
                       check=True, stdout=subprocess.DEVNULL, timeout=300)
        tarball = Path(download) / f"three-{THREE_VERSION}.tgz"
        integrity = "sha512-" + base64.b64encode(hashlib.sha512(tarball.read_bytes()).digest()).decode()
        if integrity != THREE_INTEGRITY:
            raise RuntimeError(f"three@{THREE_VERSION}'s tarball is {integrity}, expected {THREE_INTEGRITY}")
        with tarfile.open(tarball) as archive:
            for name in THREE_FILES:
                target = vendor / name
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(archive.extractfile(f"package/{name}").read())
    stamp.write_text(THREE_VERSION + "\n")
    return vendor


def gltf_chunks(glb: bytes) -> tuple[dict, bytes]:
    """The JSON and the rest (the BIN chunk, header included) of a GLB (glTF 2.0 §4.4)."""
    magic, version, _ = struct.unpack("<4sII", glb[:12])
    length, kind = struct.unpack("<I4s", glb[12:20])
    if magic != b"glTF" or version != 2 or kind != b"JSON":
        raise ValueError(f"not a glTF 2.0 binary (magic {magic!r}, version {version}, first chunk {kind!r})")
    return json.loads(glb[20:20 + length]), glb[20 + length:]


def z_up_copy(glb: bytes) -> bytes:
    """The GLB with every root node's own transform removed: the room left in its z-up frame, as an
    exporter that forgot glTF's y-up would write it (the negative case of the check)."""
    gltf, rest = gltf_chunks(glb)
    for index in gltf["scenes"][gltf.get("scene", 0)]["nodes"]:
        for key in ("matrix", "rotation", "translation", "scale"):
            gltf["nodes"][index].pop(key, None)
    text = json.dumps(gltf).encode()
    text += b" " * (-len(text) % 4)  # chunks are 4-byte aligned, JSON padded with spaces
    return struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(text) + len(rest)) + struct.pack("<I4s", len(text), b"JSON") \
        + text + rest


def served(glb: bytes) -> tuple[http.server.ThreadingHTTPServer, str]:
    """A loopback HTTP server of the page (PAGE_DIR) with ``glb`` as /scene.glb, and the page's URL."""

    class Handler(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(PAGE_DIR), **kwargs)

        def do_GET(self) -> None:
            if self.path.split("?")[0] != "/scene.glb":
                return super().do_GET()
            self.send_response(200)
            self.send_header("Content-Type", "model/gltf-binary")
            self.send_header("Content-Length", str(len(glb)))
            self.end_headers()
            self.wfile.write(glb)

        def log_message(self, *args) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/index.html?glb=scene.glb"


def to_gltf(points: np.ndarray) -> np.ndarray:
    """Room-frame points (N, 3), z up, in glTF's y-up world: (x, y, z) -> (x, z, -y)."""
    return np.asarray(points, dtype=float) @ Z_UP_TO_Y_UP[:3, :3].T


def expected_boxes(objects: list[dict], catalog_root: Path | None, lines_path: Path) -> dict[int, np.ndarray]:
    """Each object's expected box corners (8, 3), room frame: its catalog model's extents x scale at
    its pose, or, for a model not in the catalog, the box it was fitted to (the last line of
    recompositions.jsonl), which is what scene.glb draws then."""
    from common.catalog import Catalog

    catalog = Catalog.load(catalog_root)
    known = {m.id for m in catalog.models}
    fitted = {}
    if lines_path.exists():
        lines = lines_path.read_text().splitlines()
        fitted = {o["id"]: o["obb"] for o in json.loads(lines[-1])["objects"]} if lines else {}
    boxes = {}
    for obj in objects:
        if obj["cad_id"] in known:
            extents = np.asarray(catalog.get(obj["cad_id"]).extents) * np.asarray(obj["scale"])
            boxes[obj["id"]] = obb_corners(np.asarray(obj["translation"]), quat_to_matrix(np.asarray(obj["rotation"])),
                                           extents)
        elif obj["id"] in fitted:
            box = fitted[obj["id"]]
            boxes[obj["id"]] = obb_corners(np.asarray(box["center"]), quat_to_matrix(np.asarray(box["rotation"])),
                                           np.asarray(box["extents"]))
    return boxes


def check_layout(nodes: dict, layout: dict) -> list[str]:
    """(a): one failure line per way the floor is not level where the layout has it, or a wall does
    not stand from the floor to its height, in three.js's world."""
    failures = []
    floor = nodes.get("floor")
    if floor is None or floor["min"] is None:
        return ["no node 'floor'"]
    low, high = np.asarray(floor["min"]), np.asarray(floor["max"])
    footprint = to_gltf(np.column_stack([layout["floor"], np.full(len(layout["floor"]), layout["floor_z"])]))
    print(f"  floor: {100 * (high[1] - low[1]):.1f} cm tall along y (at most {100 * FLOOR_MAX_THICKNESS_M:.0f}), "
          f"top at y = {high[1]:.3f} m, {high[0] - low[0]:.2f} x {high[2] - low[2]:.2f} m across x, z")
    if high[1] - low[1] > FLOOR_MAX_THICKNESS_M:
        failures.append(f"the floor is {high[1] - low[1]:.2f} m tall along y: not level")
    if abs(high[1] - layout["floor_z"]) > TOLERANCE_M:
        failures.append(f"the floor's top is at y = {high[1]:.3f} m, the layout's at {layout['floor_z']:.3f} m")
    for axis in (0, 2):
        if max(abs(low[axis] - footprint[:, axis].min()), abs(high[axis] - footprint[:, axis].max())) > TOLERANCE_M:
            failures.append(f"the floor spans {'xyz'[axis]} {low[axis]:.2f}..{high[axis]:.2f} m, the layout "
                            f"{footprint[:, axis].min():.2f}..{footprint[:, axis].max():.2f} m")
    heights = []
    for index, wall in enumerate(layout["walls"]):
        node = nodes.get(f"wall_{index}")
        if np.linalg.norm(np.subtract(wall["p1"], wall["p0"])) < 1e-6:
            continue  # a zero-length wall is not exported
        if node is None or node["min"] is None:
            failures.append(f"no node 'wall_{index}'")
            continue
        foot, top = node["min"][1], node["max"][1]
        heights.append(top - foot)
        if abs(foot - layout["floor_z"]) > TOLERANCE_M or abs(top - foot - wall["height"]) > TOLERANCE_M:
            failures.append(f"wall_{index} spans y {foot:.2f}..{top:.2f} m, not the floor to its {wall['height']:.2f} m")
    if heights:
        expected = sorted({round(w["height"], 2) for w in layout["walls"]})
        print(f"  walls: {len(heights)}, {min(heights):.3f}..{max(heights):.3f} m tall along y "
              f"(layout: {', '.join(f'{h:.2f}' for h in expected)} m)")
    return failures


def object_problems(node: dict | None, obj: dict, floor_top_m: float, box: np.ndarray | None) -> list[str]:
    """What is wrong with one object of recomposition.json in three.js's scene (its node, or None):
    missing, outside its expected box (8, 3; room frame) or below the floor (where the pose itself
    does not sink it), or wearing another material than its category's."""
    if node is None or node["min"] is None:
        return ["not in the scene"]
    problems = []
    low, high = np.asarray(node["min"]), np.asarray(node["max"])
    lowest_m = floor_top_m
    if box is not None:
        expected = to_gltf(box)
        expected_low, expected_high = expected.min(axis=0), expected.max(axis=0)
        # the model lies inside its box at its pose, so its bounds lie inside the box's bounds
        if np.any(low < expected_low - TOLERANCE_M) or np.any(high > expected_high + TOLERANCE_M):
            problems.append(f"spans {np.round(low, 2).tolist()}..{np.round(high, 2).tolist()} m, outside its box's "
                            f"{np.round(expected_low, 2).tolist()}..{np.round(expected_high, 2).tolist()} m")
        lowest_m = min(floor_top_m, expected_low[1])
    if low[1] < lowest_m - TOLERANCE_M:
        problems.append(f"reaches y = {low[1]:.2f} m, below the floor's {floor_top_m:.2f} m")
    want = category_colour(obj["category"])[:3]
    if not node["materials"]:
        problems.append("no material")
    for material in node["materials"]:
        colour = np.frombuffer(bytes.fromhex(material["colour"][1:]), dtype=np.uint8)
        if material["name"] != obj["category"] or material["vertexColors"] \
                or np.abs(colour.astype(int) - want).max() > COLOUR_TOLERANCE:
            problems.append(f"material {material['name']} {material['colour']}"
                            f"{' with vertex colours' if material['vertexColors'] else ''}, "
                            f"not {obj['category']} #{bytes(want).hex()}")
    return problems


def check_objects(nodes: dict, objects: list[dict], floor_top_m: float, boxes: dict[int, np.ndarray]) -> list[str]:
    """(b): one failure line per object of recomposition.json that three.js's scene lacks, that sinks
    below the floor, sits elsewhere than its box or wears another material than its category's."""
    failures = []
    for obj in objects:
        name = f"object_{obj['id']}"
        problems = object_problems(nodes.get(name), obj, floor_top_m, boxes.get(obj["id"]))
        if problems:
            failures.append(f"{name} ({obj['category']}): {'; '.join(problems)}")
        elif obj["id"] in boxes and (sunk_m := floor_top_m - to_gltf(boxes[obj["id"]])[:, 1].min()) > TOLERANCE_M:
            print(f"  note: {obj['category']} #{obj['id']}'s pose sinks it {100 * sunk_m:.1f} cm into the floor "
                  f"(the recomposition's estimate; the file draws it where the pose says)")
    print(f"  objects: {len(objects) - len(failures)} of {len(objects)} in the scene, on the floor, at their poses, "
          f"in their category's material")
    return failures


def framed(layout: dict, eye: np.ndarray, target: np.ndarray) -> dict:
    """window.view's arguments for an eye and target in the room's frame: both in glTF's world, and
    the walls the eye is outside of (those that stand between it and the room) hidden."""
    floor = np.asarray(layout["floor"], dtype=float)
    hidden = []
    for index, wall in enumerate(layout["walls"]):
        p0, p1 = np.asarray(wall["p0"], dtype=float), np.asarray(wall["p1"], dtype=float)
        normal = np.array([p1[1] - p0[1], p0[0] - p1[0]])
        middle = (p0 + p1) / 2
        if normal @ (middle - floor.mean(axis=0)) < 0:
            normal = -normal  # outwards
        if normal @ (eye[:2] - middle) > 0:
            hidden.append(f"wall_{index}")
    return {"eye": to_gltf(eye[None])[0].tolist(), "target": to_gltf(target[None])[0].tolist(), "fovDeg": FOV_Y_DEG,
            "hidden": hidden}


def side_view(layout: dict, axis: int) -> dict:
    """A horizontal view along the floor, EYE_HEIGHT_M above it, from the room's -x side looking
    along +x (``axis`` 0) or from its -y side looking along +y (1), far enough back to frame the
    floor's breadth and 2.2 m of height."""
    floor = np.asarray(layout["floor"], dtype=float)
    low, high = floor.min(axis=0), floor.max(axis=0)
    across = 1 - axis
    half_fov = np.radians(FOV_Y_DEG) / 2
    back = max((high[across] - low[across] + 1.0) / 2 / (np.tan(half_fov) * WINDOW[0] / WINDOW[1]),
               (2.2 - EYE_HEIGHT_M) / np.tan(half_fov))
    target = np.append((low + high) / 2, layout["floor_z"] + EYE_HEIGHT_M)
    eye = target.copy()
    eye[axis] = low[axis] - back
    return framed(layout, eye, target)


def oblique_view(layout: dict) -> dict:
    """A view down onto the floor from OBLIQUE_ELEVATION_DEG above the horizon, bearing
    OBLIQUE_AZIMUTH_DEG, framing the floor's diagonal: the picture for the docs."""
    floor = np.asarray(layout["floor"], dtype=float)
    low, high = floor.min(axis=0), floor.max(axis=0)
    target = np.append((low + high) / 2, layout["floor_z"] + 0.5)
    distance = (np.linalg.norm(high - low) / 2 + 0.5) / np.tan(np.radians(FOV_Y_DEG) / 2)
    elevation, azimuth = np.radians(OBLIQUE_ELEVATION_DEG), np.radians(OBLIQUE_AZIMUTH_DEG)
    eye = target + distance * np.array([np.sin(azimuth) * np.cos(elevation), -np.cos(azimuth) * np.cos(elevation),
                                        np.sin(elevation)])
    return framed(layout, eye, target)


def rendered(browser: Chromium, view: dict) -> np.ndarray:
    """A screenshot of the page after three.js has drawn ``view`` (window.view's arguments)."""
    browser.evaluate(f"window.view({json.dumps(view)})")
    return browser.screenshot()


def check_colours(browser: Chromium, objects: list[dict], boxes: dict[int, np.ndarray], views: list[dict]) -> list[str]:
    """(c): one failure line per object that, drawn alone in each of the side ``views``, shows too few
    pixels of its category's hue, or shows them outside where its expected box projects. Two side
    views at right angles: turned about x, an object seen along y moves only by its height minus its
    distance along y, so it can land where it belongs; seen along x, it moves by √2 times its
    distance from the x axis."""
    failures = []
    for obj in objects:
        name = f"object_{obj['id']}"
        if obj["id"] not in boxes:
            failures.append(f"{name}: no expected box (its model is not in the catalog, no recompositions.jsonl)")
            continue
        hue = colorsys.rgb_to_hsv(*category_colour(obj["category"])[:3] / 255)[0]
        shown = []
        for view in views:
            image = rendered(browser, {**view, "only": [name]})
            corners = np.asarray(browser.evaluate(f"window.project({json.dumps(to_gltf(boxes[obj['id']]).tolist())})"))
            inside = binary_dilation(polygon_mask(image.shape[:2], corners), iterations=BOX_MARGIN_PX)
            matching = hue_mask(image, hue)
            count = int(matching.sum())
            shown.append((count, matching[inside].sum() / count if count else 0.0))
        verdict = "ok" if all(count >= MIN_PIXELS and share >= MIN_INSIDE_SHARE for count, share in shown) else "MISSING"
        described = ", ".join(f"{count:6d} px {100 * share:5.1f} % in its box" for count, share in shown)
        print(f"  {obj['category']:>10} #{obj['id']:<3} {described}: {verdict}")
        if verdict != "ok":
            failures.append(f"{name} ({obj['category']}): its hue {described} (views along x, y)")
    return failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("glb", type=Path, help="a scene.glb, with its recomposition.json beside it")
    parser.add_argument("--png", type=Path, help="where to save the oblique and side views, side by side")
    parser.add_argument("--catalog", type=Path, help="catalog root (default: the cache dir)")
    parser.add_argument("--z-up", action="store_true", help="check a copy with the root's turn removed (must fail)")
    parser.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for three.js to load the file")
    arguments = parser.parse_args()
    started = time.monotonic()
    record = json.loads((arguments.glb.parent / "recomposition.json").read_text())
    layout, objects = record["layout"], record["objects"]
    if not objects:
        print("the recomposition places no object: nothing to check")
        return 1
    glb = arguments.glb.read_bytes()
    if arguments.z_up:
        glb = z_up_copy(glb)
        print(f"checking a z-up copy of {arguments.glb} (its '{ROOT_NODE}' root left unturned): it must fail")
    vendored_three()
    boxes = expected_boxes(objects, arguments.catalog, arguments.glb.parent / "recompositions.jsonl")
    server, url = served(glb)
    browser = Chromium(url, arguments.glb.parent / "chromium-glb.log", WINDOW)
    try:
        result = browser.wait_for("window.result", arguments.timeout)
        if "error" in result:
            print(f"three.js could not load {arguments.glb}: {result['error']}")
            return 1
        nodes = result["nodes"]
        print(f"three.js r{result['three']} loaded {arguments.glb}: {len(nodes)} nodes")
        failures = check_layout(nodes, layout)
        floor_top = nodes["floor"]["max"][1] if nodes.get("floor", {}).get("max") else layout["floor_z"]
        failures += check_objects(nodes, objects, floor_top, boxes)
        sides = [side_view(layout, axis=0), side_view(layout, axis=1)]
        if arguments.png is not None:
            picture = np.hstack([rendered(browser, oblique_view(layout)), rendered(browser, sides[1])])
            arguments.png.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(picture).quantize(256).save(arguments.png, optimize=True)  # a palette: a third of the bytes
            print(f"  saved {arguments.png} (oblique | side view)")
        print("each object alone in the side views along x and y, pixels of its hue:")
        failures += check_colours(browser, objects, boxes, sides)
    finally:
        browser.close()
        server.shutdown()
    seconds = time.monotonic() - started
    if failures:
        print(f"scene.glb does not stand up in three.js ({len(failures)} failures, {seconds:.0f} s):\n  "
              + "\n  ".join(failures))
        return 1
    print(f"scene.glb stands up in three.js: level floor, upright walls, {len(objects)} of {len(objects)} objects "
          f"on the floor in their colours ({seconds:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
