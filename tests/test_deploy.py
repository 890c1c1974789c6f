"""Deployment files: docker-compose, zenoh configs and deployment configs are valid.

There is no Docker engine here, so the compose file is checked statically: every service runs
a `recompose` command the CLI accepts, and it lists the same services as the launcher.
"""

from __future__ import annotations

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


def _parses(argv: list[str]) -> click.Context:
    """Parse ``recompose <argv>`` with the real CLI without running it."""
    group = typer.main.get_command(app)
    parent = click.Context(group, info_name="recompose")
    name, command, rest = group.resolve_command(parent, list(argv))
    return command.make_context(name, rest, parent=parent)


def test_compose_lists_the_launcher_services():
    assert set(COMPOSE["services"]) == set(SERVICES) | {"router"}


@pytest.mark.parametrize("name", sorted(COMPOSE["services"]))
def test_every_compose_service_runs_a_valid_recompose_command(name):
    command = COMPOSE["services"][name]["command"]
    assert command[0] == "recompose"
    context = _parses(command[1:])
    if name == "router":
        assert context.info_name == "router"
    else:
        assert context.info_name == "run" and context.params["service"] == name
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


@pytest.mark.parametrize("path", sorted((ROOT / "deploy").rglob("*.yaml")), ids=lambda p: p.name)
def test_deployment_configs_load(path):
    deployment = load_deployment(path, env={})
    assert deployment.robot and deployment.scan


def test_dockerfile_installs_the_package_and_system_libraries():
    text = (ROOT / "deploy" / "docker" / "Dockerfile").read_text()
    for needle in ("libusb-1.0-0", "libgl1", "libgomp1", "torch==2.13.0", "pip install --no-cache-dir ."):
        assert needle in text
