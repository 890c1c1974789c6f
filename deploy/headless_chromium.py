"""Headless Chromium driven over the DevTools protocol, and the pixel tests run on its screenshots.

Shared by the browser checks of ``deploy/check-viewers.sh``: ``viewer_check.py`` (rerun's web
viewer) and ``glb_check.py`` (scene.glb in three.js). Chromium is Debian's ``chromium``; WebGL
renders through SwiftShader (``--use-angle=swiftshader --enable-unsafe-swiftshader``), so no GPU
or display is needed. The protocol runs on a pipe (``--remote-debugging-pipe``: fds 3 and 4 of the
child, NUL-separated JSON), so no port is opened and no Python package is needed. Chromium's own
``--screenshot`` fires before a WebGL app has drawn, which is why the page is driven instead.
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
from PIL import Image

HUE_TOLERANCE = 0.02
"""How far (of a full turn) a pixel's hue may be from its category's; category hues are 1/14 apart."""


class Chromium:
    """Headless Chromium on ``url``, driven over the DevTools protocol on a pipe (fds 3 and 4 of the child).

    ``window`` is the viewport in CSS pixels at device scale 1, so screenshot pixels are CSS pixels.
    """

    def __init__(self, url: str, log_path: Path, window: tuple[int, int] = (1600, 900)):
        to_child, self._to_chromium = os.pipe()
        self._from_chromium, from_child = os.pipe()

        def pipes_on_3_and_4() -> None:
            inbound, outbound = os.dup(to_child), os.dup(from_child)
            os.dup2(inbound, 3)
            os.dup2(outbound, 4)

        self._log = open(log_path, "w")  # noqa: SIM115 - open for the browser's lifetime
        self.process = subprocess.Popen(
            [shutil.which("chromium") or "chromium", "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
             "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
             f"--window-size={window[0]},{window[1]}", "--remote-debugging-pipe", url],
            preexec_fn=pipes_on_3_and_4, close_fds=False, stdout=self._log, stderr=subprocess.STDOUT)
        os.close(to_child)
        os.close(from_child)
        self._buffer = b""
        self._id = 0
        pages = [t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page"]
        self._session = self.call("Target.attachToTarget", {"targetId": pages[0]["targetId"], "flatten": True})["sessionId"]
        self.call("Emulation.setDeviceMetricsOverride", {"width": window[0], "height": window[1],
                                                         "deviceScaleFactor": 1, "mobile": False}, page=True)

    def call(self, method: str, params: dict | None = None, page: bool = False) -> dict:
        """Send one DevTools command and wait for its result (events in between are dropped)."""
        self._id += 1
        command = {"id": self._id, "method": method, "params": params or {}}
        if page:
            command["sessionId"] = self._session
        os.write(self._to_chromium, json.dumps(command).encode() + b"\0")
        while True:
            while b"\0" not in self._buffer:
                chunk = os.read(self._from_chromium, 1 << 20)
                if not chunk:
                    raise RuntimeError("chromium closed its DevTools pipe (see its log)")
                self._buffer += chunk
            raw, self._buffer = self._buffer.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def evaluate(self, expression: str):
        """The JSON value of a JavaScript expression in the page (a promise is awaited); a thrown
        exception is raised here with the page's message."""
        reply = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                               "awaitPromise": True}, page=True)
        if "exceptionDetails" in reply:
            details = reply["exceptionDetails"]
            raise RuntimeError(f"{expression[:60]}: {details.get('exception', {}).get('description', details['text'])}")
        return reply["result"].get("value")

    def wait_for(self, expression: str, timeout_s: float, period_s: float = 0.5):
        """The value of ``expression`` once it is not null/undefined, polled every ``period_s``;
        TimeoutError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (value := self.evaluate(expression)) is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{expression} still unset after {timeout_s:.0f} s")
            time.sleep(period_s)
        return value

    def screenshot(self) -> np.ndarray:
        """(H, W, 3) uint8 of the page now."""
        png = base64.b64decode(self.call("Page.captureScreenshot", {"format": "png"}, page=True)["data"])
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))

    def settled(self, timeout_s: float, period_s: float = 10.0) -> np.ndarray:
        """A screenshot once two in a row agree (below the viewer's top bar, whose latency figure
        ticks), or the last one after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        previous = None
        while True:
            time.sleep(period_s)
            shot = self.screenshot()
            if previous is not None and np.abs(shot[40:].astype(int) - previous[40:].astype(int)).mean() < 0.5:
                return shot
            if time.monotonic() > deadline:
                print(f"  the page did not settle within {timeout_s:.0f} s; using the last screenshot")
                return shot
            previous = shot

    def close(self) -> None:
        self.process.terminate()
        self.process.wait(timeout=30)
        self._log.close()


def hue_mask(image: np.ndarray, hue: float) -> np.ndarray:
    """Pixels of ``image`` (H, W, 3) whose hue is within HUE_TOLERANCE of ``hue`` and that are coloured
    (saturation and value at least 0.25): the category's colour, whatever the shading."""
    hsv = np.asarray(Image.fromarray(image).convert("HSV"), dtype=np.float64) / 255
    distance = np.abs(hsv[..., 0] - hue)
    distance = np.minimum(distance, 1 - distance)
    return (distance < HUE_TOLERANCE) & (hsv[..., 1] >= 0.25) & (hsv[..., 2] >= 0.25)


def polygon_mask(shape: tuple[int, int], corners: np.ndarray) -> np.ndarray:
    """Pixels of an image of ``shape`` (H, W) inside the convex hull of projected corners (N, 2)."""
    from PIL import ImageDraw
    from scipy.spatial import ConvexHull

    hull = corners[ConvexHull(corners).vertices]
    canvas = Image.new("1", (shape[1], shape[0]), 0)
    ImageDraw.Draw(canvas).polygon([tuple(p) for p in hull], fill=1)
    return np.asarray(canvas, dtype=bool)
