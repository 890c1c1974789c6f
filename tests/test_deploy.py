"""Deployment files: docker-compose, zenoh configs and deployment configs are valid.

The compose file is checked statically (every service runs a `recompose` command the CLI
accepts, and it lists the same services as the launcher) and by docker-compose itself, which
resolves the `gpu` profile's services without an engine.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
from pathlib import Path

import click
import pytest
import typer
import yaml
import zenoh

from common.config import load_deployment
from services.app.cli import app
from services.app.registry import EXPERTS, SERVICES

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
GPU_SERVICES = {name for name, service in COMPOSE["services"].items() if "gpu" in service.get("profiles", [])}


def _parses(argv: list[str]) -> click.Context:
    """Parse ``recompose <argv>`` with the real CLI without running it."""
    group = typer.main.get_command(app)
    parent = click.Context(group, info_name="recompose")
    name, command, rest = group.resolve_command(parent, list(argv))
    return command.make_context(name, rest, parent=parent)


def test_compose_lists_the_launcher_services():
    assert set(COMPOSE["services"]) - GPU_SERVICES == set(SERVICES) | {"router", "prepare"}


@pytest.mark.skipif(shutil.which("docker-compose") is None, reason="docker-compose is not installed")
def test_the_gpu_profile_runs_the_experts_on_the_cuda_image_with_a_gpu_each():
    resolved = subprocess.run(["docker-compose", "--profile", "gpu", "config"], cwd=ROOT, capture_output=True,
                              text=True, check=True, timeout=60, env={"PATH": "/usr/bin:/bin:/usr/local/bin"})
    services = yaml.safe_load(resolved.stdout)["services"]
    assert {f"{name}-gpu" for name in EXPERTS} == GPU_SERVICES <= set(services)
    for name in EXPERTS:
        gpu, cpu = services[f"{name}-gpu"], services[name]
        assert gpu["command"] == cpu["command"] and gpu["image"] == "recompose:cuda"
        assert gpu["build"]["args"]["VARIANT"] == "cuda" and "VARIANT" not in cpu["build"]["args"]
        (device,) = gpu["deploy"]["resources"]["reservations"]["devices"]
        assert device["driver"] == "nvidia" and "gpu" in device["capabilities"]
        assert "profiles" not in cpu


@pytest.mark.parametrize("name", sorted(COMPOSE["services"]))
def test_every_compose_service_runs_a_valid_recompose_command(name):
    # ${VAR:-default} as compose substitutes it with VAR unset
    command = [re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", part) for part in COMPOSE["services"][name]["command"]]
    assert command[0] == "recompose"
    context = _parses(command[1:])
    if name in ("router", "prepare"):
        assert context.info_name == name
    else:
        assert context.info_name == "run" and context.params["service"] == name.removesuffix("-gpu")
        config = context.params["config"]
        assert config is not None and (ROOT / "deploy" / config.name).exists()


def test_experts_are_scalable():
    for name in EXPERTS:
        service = COMPOSE["services"][name]
        assert "container_name" not in service and "ports" not in service


@pytest.mark.parametrize("path", sorted((ROOT / "deploy").rglob("*.json5")), ids=lambda p: p.name)
def test_zenoh_configs_load(path):
    config = zenoh.Config.from_file(str(path))
    assert config.get_json("mode") in ('"client"', '"router"', '"peer"')


@pytest.mark.parametrize("path", sorted(p for p in (ROOT / "deploy").rglob("*.yaml") if "calibration" not in p.parts),
                         ids=lambda p: p.name)
def test_deployment_configs_load(path):
    deployment = load_deployment(path, env={})
    assert deployment.robot and deployment.scan


def test_the_mount_calibration_loads():
    from services.capture.rig import CameraMount

    mount = CameraMount.load(ROOT / "deploy" / "robot" / "calibration" / "camera_mount.yaml")
    assert mount.T_base_cam[2, 3] == pytest.approx(1.3) and mount.tilt == pytest.approx(math.radians(15))


def test_dockerfile_installs_the_lock_and_system_libraries_with_base_and_torch_as_arguments():
    text = (ROOT / "deploy" / "docker" / "Dockerfile").read_text()
    for needle in ("libusb-1.0-0", "libgl1", "libegl1", "libgomp1", "--require-hashes", "requirements/all.txt",
                   "pip install --no-cache-dir --no-deps"):
        assert needle in text
    arguments = set(re.findall(r"^ARG (\w+)", text, flags=re.M))
    assert {"BASE_IMAGE", "VARIANT", "TORCH_FIND_LINKS"} <= arguments
    assert re.search(r"^FROM \$\{BASE_IMAGE\}", text, flags=re.M)


def test_the_build_context_leaves_out_local_state():
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert {".venv", "out", ".git"} <= set(ignored)
