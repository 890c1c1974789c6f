"""Deployment configuration: files, environment overrides, strict parsing."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from common.config import from_dict, load_deployment, service_config


@dataclass
class FusionLike:
    voxel_size_m: float = 0.01
    """Voxel size, metres."""
    cap: int = 8000


def test_yaml_file_and_env_overrides(tmp_path):
    path = tmp_path / "d.yaml"
    path.write_text("robot: r7\ntransport: {mode: peer, listen: [tcp/127.0.0.1:9000]}\n"
                    "services: {fusion: {voxel_size_m: 0.02}}\n")
    env = {"RECOMPOSE_SCAN": "scan-9", "RECOMPOSE_CONNECT": "tcp/10.0.0.2:7447, tcp/10.0.0.3:7447",
           "RECOMPOSE__SERVICES__FUSION__CAP": "4000"}
    deployment = load_deployment(path, env=env)
    assert (deployment.robot, deployment.scan) == ("r7", "scan-9")
    assert deployment.transport.mode == "peer"
    assert deployment.transport.connect == ["tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447"]
    assert deployment.transport.listen == ["tcp/127.0.0.1:9000"]
    assert service_config(deployment, "fusion", FusionLike) == FusionLike(voxel_size_m=0.02, cap=4000)


def test_json5_file(tmp_path):
    path = tmp_path / "d.json5"
    path.write_text("{robot: 'r2', // comment\n health_period_s: 5}")
    assert load_deployment(path, env={}).health_period_s == 5.0


def test_defaults_without_a_file():
    deployment = load_deployment(None, env={})
    assert deployment.transport.connect == ["tcp/127.0.0.1:7447"]
    assert deployment.transport.multicast_scouting is False


@pytest.mark.parametrize("data, needle", [
    ({"voxel": 1}, "unknown keys ['voxel']"),
    ({"cap": "many"}, "expected int"),
    ({"cap": True}, "expected int"),
])
def test_strict_parsing(data, needle):
    with pytest.raises(ValueError, match=None) as info:
        from_dict(FusionLike, data)
    assert needle in str(info.value)


def test_unreadable_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="cannot read config"):
        load_deployment(tmp_path / "missing.yaml", env={})
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [unclosed")
    with pytest.raises(ValueError, match="does not parse"):
        load_deployment(bad, env={})


def test_the_scan_id_can_come_from_a_file_and_a_bad_one_is_refused(tmp_path):
    scan_file = tmp_path / "scan-id"
    scan_file.write_text("ours-0-1797487278370\n")
    assert load_deployment(None, env={"RECOMPOSE_SCAN_FILE": str(scan_file)}).scan == "ours-0-1797487278370"
    both = {"RECOMPOSE_SCAN_FILE": str(scan_file), "RECOMPOSE_SCAN": "explicit"}
    assert load_deployment(None, env=both).scan == "explicit"
    for bad in ("", "two words", "a/b"):
        scan_file.write_text(bad)
        with pytest.raises(ValueError, match="RECOMPOSE_SCAN_FILE"):
            load_deployment(None, env={"RECOMPOSE_SCAN_FILE": str(scan_file)})
    with pytest.raises(ValueError, match="cannot read"):
        load_deployment(None, env={"RECOMPOSE_SCAN_FILE": str(tmp_path / "missing")})
