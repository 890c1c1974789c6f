"""Service processes that end (common/service_process.py): ``recompose run`` over a real router.

SIGTERM stops every registered service with exit code 0 within seconds, also one waiting on an
expert that never answers; a service that cannot start (no catalog, a configure that raises) or
that hits a fatal error exits 1 with one ``fatal error`` line, instead of hanging on the
threads Zenoh holds.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common import keys
from common.config import DeploymentConfig, TransportConfig, to_dict
from services.app.launcher import EmbeddedRouter
from services.app.registry import SERVICES

SUPPORT = str(Path(__file__).resolve().parents[1] / "support")
STOP_WITHIN_S = 5.0
"""How long a service may take to exit after SIGTERM, seconds."""


class ServiceProcess:
    """One ``python -m services.app.cli run NAME`` child, its output in a log file."""

    def __init__(self, name: str, config: Path, log: Path, cache: Path, instance: str | None = None):
        self.log = log
        env = {**os.environ, "PYTHONPATH": SUPPORT, "RECOMPOSE_CACHE": str(cache), "OMP_NUM_THREADS": "1"}
        command = [sys.executable, "-m", "services.app.cli", "run", name, "--config", str(config)]
        with open(log, "wb") as out:
            self.process = subprocess.Popen(command + (["--instance", instance] if instance else []), env=env,
                                            stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def wait_for(self, text: str, timeout_s: float) -> bool:
        """True once ``text`` is in the output; False on timeout or when the process ended without it."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.process.poll() is not None:
                return text in self.output()
            time.sleep(0.1)
        return False

    def terminate(self) -> tuple[int | None, float]:
        """SIGTERM; the exit code (None if still running after STOP_WITHIN_S) and the seconds it took."""
        started = time.monotonic()
        self.process.send_signal(signal.SIGTERM)
        try:
            code = self.process.wait(timeout=STOP_WITHIN_S)
        except subprocess.TimeoutExpired:
            code = None
        return code, time.monotonic() - started

    def kill(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


def write_config(path: Path, endpoint: str, robot: str = "r1", **services: dict) -> Path:
    deployment = DeploymentConfig(robot=robot, scan="s1", services=services, health_period_s=0.5,
                                  transport=TransportConfig(mode="client", connect=[endpoint], listen=[]))
    path.write_text(json.dumps(to_dict(deployment)))
    return path


@pytest.fixture(scope="module")
def router():
    router = EmbeddedRouter()
    yield router
    router.close()


@pytest.fixture(scope="module")
def running_stack(router, tiny_catalog, tmp_path_factory):
    """Every service of the registry running at once, each as `recompose run NAME`.

    Capture, fusion, perception and retrieval run for robot r1; planner and recorder for r2, where
    no capture or fusion runs, so the planner waits for its stack instead of starting a scan.
    """
    from sim.rooms import generate_room

    work = tmp_path_factory.mktemp("stack")
    spec_path = work / "scene_spec.json"
    generate_room(3, tiny_catalog, split="test").save(spec_path)
    catalog = str(tiny_catalog.root)
    r1 = write_config(work / "r1.json", router.endpoint,
                      capture={"checkpoint_dir": str(work / "state"),
                               "sim": {"scene": str(spec_path), "catalog": catalog, "renderer": "raycast"}},
                      fusion={"checkpoint_dir": str(work / "state")},
                      retrieval={"catalog_dir": catalog, "cache_dir": str(work / "retrieval"), "weights": "none"},
                      perception={"catalog_dir": catalog})
    r2 = write_config(work / "r2.json", router.endpoint, robot="r2", planner={"catalog": catalog},
                      recorder={"out_dir": str(work / "out"), "catalog": catalog})
    config_of = {"planner": r2, "recorder": r2}
    processes = {name: ServiceProcess(name, config_of.get(name, r1), work / f"{name}.log", work / "cache")
                 for name in SERVICES}
    try:
        for name, service in processes.items():
            assert service.wait_for(" started ", timeout_s=120), f"{name} did not start:\n{service.output()}"
        yield processes
    finally:
        for service in processes.values():
            service.kill()


@pytest.mark.parametrize("name", list(SERVICES))
def test_sigterm_stops_every_service_with_exit_code_0(running_stack, name):
    service = running_stack[name]
    code, took_s = service.terminate()
    output = service.output()
    assert code == 0, f"{name}: exit code {code} after {took_s:.1f} s\n{output}"
    assert " stopping signal=SIGTERM" in output and " stopped " in output
    assert "fatal error" not in output and "Traceback" not in output


@pytest.mark.parametrize("name", ["planner", "retrieval"])
def test_a_service_without_a_catalog_exits_1_saying_so(router, tmp_path, name):
    empty_cache = tmp_path / "cache"
    empty_cache.mkdir()
    config = write_config(tmp_path / "deployment.json", router.endpoint)
    service = ServiceProcess(name, config, tmp_path / f"{name}.log", empty_cache)
    try:
        code = service.process.wait(timeout=60)
    finally:
        service.kill()
    output = service.output()
    assert code == 1, output
    fatal = [line for line in output.splitlines() if " fatal error " in line]
    assert len(fatal) == 1 and "CatalogNotFound: no CAD catalog at" in fatal[0], output


@pytest.mark.parametrize(("target", "error"), [
    ("stack_services:BrokenConfigure", "ValueError: this service cannot be configured"),
    ("stack_services:FatalTimer", "ServiceFatal: the camera is gone"),
])
def test_a_fatal_error_ends_the_process_with_exit_code_1(router, tmp_path, target, error):
    config = write_config(tmp_path / "deployment.json", router.endpoint)
    service = ServiceProcess(target, config, tmp_path / "service.log", tmp_path)
    try:
        code = service.process.wait(timeout=60)
    finally:
        service.kill()
    output = service.output()
    assert code == 1 and f"fatal error service={target.split(':')[1].lower()} error={error}" in output, output
    assert " stopped " in output  # the stop path ran: the session was closed, not abandoned


def test_sigterm_ends_a_call_to_an_expert_that_never_answers(router, tmp_path):
    import zenoh

    config = write_config(tmp_path / "deployment.json", router.endpoint)
    silent = router.session.declare_queryable(keys.rpc("silent", "w0", "probe"), zenoh.handlers.FifoChannel(8))
    token = router.session.liveliness().declare_token(keys.worker_alive("silent", "w0"))
    service = ServiceProcess("stack_services:WaitsOnExpert", config, tmp_path / "service.log", tmp_path)
    try:
        assert service.wait_for("calling the silent expert", timeout_s=60), service.output()
        time.sleep(0.3)  # inside the call, which would wait 120 s
        code, took_s = service.terminate()
    finally:
        service.kill()
        token.undeclare()
        silent.undeclare()
    output = service.output()
    assert code == 0, f"exit code {code} after {took_s:.1f} s\n{output}"
    assert "abandoned, stopping" in output and "Traceback" not in output


def test_a_process_whose_stop_blocks_still_ends_after_sigterm(router, tmp_path):
    """The backstop: a main thread blocked for good in the stop path cannot keep the process; it
    dumps its stacks and exits 1 within the stop and exit graces (and faulthandler's 2 s)."""
    config = write_config(tmp_path / "deployment.json", router.endpoint)
    service = ServiceProcess("stack_services:StopBlocks", config, tmp_path / "service.log", tmp_path)
    try:
        assert service.wait_for(" started ", timeout_s=60), service.output()
        started = time.monotonic()
        service.process.send_signal(signal.SIGTERM)
        code = service.process.wait(timeout=30)
        took_s = time.monotonic() - started
    finally:
        service.kill()
    output = service.output()
    assert code == 1 and "stop blocks" in output and "Timeout (0:00:11)!" in output, output
    assert took_s < 13.0, took_s


def test_exit_process_does_not_wait_for_a_thread_that_never_ends():
    script = ("import threading\n"
              "from common.service_process import exit_process\n"
              "threading.Thread(target=threading.Event().wait, name='held').start()\n"
              "exit_process(3, grace_s=0.5)\n")
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    assert result.returncode == 3 and time.monotonic() - started < 15
    assert "shutdown still running after 0.5 s; exiting with code 3" in result.stderr
