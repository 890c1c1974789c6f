"""The install per role: what the lock gives each machine, and what each role's code imports.

The robot computer runs the router, capture and fusion from ``recompose[robot]``, which has no
torch and no pybullet; the workstation (``recompose[workstation]``) has no pybullet. The closure
tests run the role's code in a fresh interpreter with those packages made unimportable
(tests/support/block_modules.py), as on a machine that never installed them.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCK = str(ROOT / "tests" / "support" / "block_modules.py")


def locked(name: str) -> dict[str, str]:
    """Package -> version of requirements/<name>.txt."""
    text = (ROOT / "requirements" / f"{name}.txt").read_text()
    return dict(re.findall(r"^([A-Za-z0-9_.-]+)==(\S+)", text, flags=re.M))


def test_the_lock_is_the_cpu_build_and_the_image_and_roles_are_its_subsets():
    everything = locked("dev")
    assert everything["torch"] == "2.13.0+cpu"
    assert not [name for name in everything if name.startswith("nvidia-")]
    image, robot, workstation = locked("all"), locked("robot"), locked("workstation")
    assert "torch" not in robot and "pybullet" not in robot and "open3d-cpu" in robot
    assert "pybullet" not in workstation and "torch" in workstation
    assert "pybullet" in image and "pytest" not in image
    for role in (image, robot, workstation):
        assert {name: everything.get(name) for name in role} == role  # the same versions as the full lock


def blocked_run(blocked: str, code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, BLOCK, blocked, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=300)


ROBOT_ROLE = r'''
import json, sys
import numpy as np
import services.capture.service, services.fusion.service, services.app.cli.stack, common.transport
from common.geometry import camera_pose
from common.messages import InstanceLabel, RGBDFrame, RobotPose, ViewDone
from services.fusion.scene import SceneFusion

# A wall 3 m ahead of a camera 1 m up looking along +x, and a 0.6 m box 2 m ahead (label 7).
height, width, f = 120, 160, 100.0
K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])
T = camera_pose(np.array([0.0, 0.0, 1.0]), 0.0, 0.0)
depth = np.full((height, width), 3000, np.uint16)
mask = np.zeros((height, width), np.int32)
box = (slice(30, 90), slice(50, 110))
depth[box], mask[box] = 2000, 7
frame = RGBDFrame(K=K, width=width, height=height, T_world_cam=T, color=np.full((height, width, 3), 128, np.uint8),
                  depth=depth, depth_scale=0.001, instance_mask=mask,
                  labels=[InstanceLabel(label=7, category="cabinet", score=0.9)])
fusion = SceneFusion()
fusion.integrate(frame)
state = fusion.finish_view(ViewDone(iteration=0, pose=RobotPose(), T_world_cam=T))
print(json.dumps({"objects": [[float(v) for v in o.points.mean(axis=0)] for o in state.objects],
                  "loaded": sorted(m for m in ("torch", "pybullet") if m in sys.modules)}))
'''


def test_the_robot_role_runs_capture_and_fusion_without_torch_or_pybullet():
    result = blocked_run("torch,pybullet", ROBOT_ROLE)
    assert result.returncode == 0, result.stderr[-3000:]
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["loaded"] == []
    (centre,) = report["objects"]  # the box, fused where it stands: 2 m ahead, centred, 1 m up
    assert centre[0] == pytest.approx(2.0, abs=0.05)
    assert centre[1] == pytest.approx(0.0, abs=0.05) and centre[2] == pytest.approx(1.0, abs=0.05)


def test_the_workstation_role_loads_its_services_without_pybullet():
    code = ("import sys\nfrom services.app.registry import service_class\n"
            "for name in ('perception', 'retrieval', 'planner', 'recorder'):\n"
            "    service_class(name)\n"
            "import services.perception.presets, services.retrieval.worker, services.recorder.exports\n"
            "print('pybullet' in sys.modules)")
    result = blocked_run("pybullet", code)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip().splitlines()[-1] == "False"


@pytest.mark.parametrize(("blocked", "command", "extra"), [
    ("pybullet", ["demo", "--out", "unused"], "all"),
    ("torch", ["run", "perception"], "workstation"),
    ("torch", ["train", "rgcn"], "train"),
])
def test_a_command_without_its_extra_says_which_to_install(blocked, command, extra):
    result = subprocess.run([sys.executable, BLOCK, blocked, "-m", "services.app.cli", *command],
                            capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 1
    assert f"needs the [{extra}] extra" in result.stderr and blocked in result.stderr
    assert f"pip install 'recompose[{extra}]'" in result.stderr and "Traceback" not in result.stderr
