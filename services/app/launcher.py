"""The launcher: an embedded Zenoh router plus every service as its own process (docs/architecture.md).

``recompose demo`` and tests use it to bring a whole stack up on one machine: it opens a
router session inside this process on a free loopback port (or where asked), writes the
deployment config for the children, starts each service with ``recompose run``, waits for
their liveliness tokens (failing fast, with the service's log tail, if one dies or never comes
up), supervises them (:class:`RestartPolicy`: a service that dies, or whose loop stops
publishing its Health, is restarted with a growing delay, within a budget of restarts per time
window; a restart that cannot be spawned is reported), and on exit stops everything — SIGTERM,
then SIGKILL after a grace period — leaving no process behind (children also get
PR_SET_PDEATHSIG, so they die with the launcher even if it is killed).
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import zenoh

from common import keys
from common.config import DeploymentConfig, TransportConfig, to_dict
from common.transport import alive_now, open_session
from services.app.registry import service_class

log = logging.getLogger(__name__)


class StackError(RuntimeError):
    """A service failed to start or the stack could not be brought up."""


class Interrupted(StackError):
    """The process that owns the stack got SIGTERM or SIGINT (see :func:`raise_on_termination`)."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name}")
        self.signum = signum


def raise_on_termination() -> None:
    """Make the first SIGTERM or SIGINT raise :class:`Interrupted` in the main thread.

    SIGTERM's default action ends a process at once, without running ``finally`` blocks, so the
    owner of a stack would leave its services running; raised as an exception, it unwinds through
    the ``finally`` (or ``with``) that stops the stack. Later signals are ignored so that they
    cannot cut that stop short (it is bounded: SIGKILL after its grace period). Call it from the
    main thread.
    """

    def on_signal(signum: int, _frame: object) -> None:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)
        raise Interrupted(signum)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)


@dataclass
class ServiceSpec:
    """One service process of a stack."""

    name: str
    """Registered service name (or a ``module:Class`` target)."""
    instance: str | None = None
    """Instance / worker id (experts default to ``w<index>``)."""
    env: dict[str, str] = field(default_factory=dict)
    """Extra environment variables for this process."""
    deployment: DeploymentConfig | None = None
    """The deployment this process reads, when it is not the stack's: a per-robot service of
    another robot, sharing the stack's router and expert workers (its transport is the stack's)."""

    @property
    def label(self) -> str:
        """How the stack names this process: the service name, plus the instance if any, plus the
        robot of a per-robot service of another deployment (``capture@robot1``)."""
        name = service_class(self.name).name
        label = f"{name}-{self.instance}" if self.instance else name
        return f"{label}@{self.deployment.robot}" if self.deployment is not None else label


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    libc = ctypes.CDLL("libc.so.6", use_errno=True)
    libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class EmbeddedRouter:
    """A Zenoh session in router mode inside this process."""

    def __init__(self, listen: list[str] | None = None):
        self.listen = listen or [f"tcp/127.0.0.1:{free_port()}"]
        self.session: zenoh.Session = self._open()
        self.restarts = 0
        """Times :meth:`restart` brought the router back."""
        self._on_reopen: list[Callable[[zenoh.Session], None]] = []

    def _open(self) -> zenoh.Session:
        return open_session(TransportConfig(mode="router", connect=[], listen=self.listen))

    def on_reopen(self, declare: Callable[[zenoh.Session], None]) -> None:
        """Call ``declare(session)`` each time :meth:`restart` has opened the router's new session
        (what the owner declared on the old one is gone with it)."""
        self._on_reopen.append(declare)

    def restart(self, down_s: float = 1.0) -> None:
        """Close the router, stay down ``down_s`` (every client loses its routes and whatever is
        published meanwhile), and open it again on the same endpoints; clients reconnect by
        themselves. A router crash and restart, as a deployment's would be."""
        self.session.close()
        time.sleep(down_s)
        deadline = time.monotonic() + 10.0
        while True:
            try:
                self.session = self._open()
                break
            except Exception:  # the port may still be held for a moment after the close
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.restarts += 1
        for declare in self._on_reopen:
            declare(self.session)

    @property
    def endpoint(self) -> str:
        """The endpoint clients connect to (0.0.0.0 listeners are reached on loopback)."""
        return self.listen[0].replace("0.0.0.0", "127.0.0.1")

    def close(self) -> None:
        self.session.close()


@dataclass(frozen=True)
class RestartPolicy:
    """How the stack supervises its services once they are up."""

    max_restarts: int = 3
    """Restarts of one service allowed within ``window_s``; past that it stays down (reported)."""
    window_s: float = 300.0
    """The budget's time window, seconds."""
    backoff_s: float = 0.5
    """Delay before a service's first restart in the window, doubled for each further one, seconds."""
    max_backoff_s: float = 15.0
    """Longest delay before a restart, seconds."""
    health_timeout_s: float = 0.0
    """A running service whose Health has not come for this long is killed and restarted (its loop
    is stuck, or the process is frozen), seconds; 0: not watched. Give a loop room for its longest
    handler (an expert call may take a minute)."""

    def delay_s(self, recent: int) -> float:
        """The delay before the next restart, after ``recent`` restarts within the window."""
        return min(self.backoff_s * 2.0**recent, self.max_backoff_s)


class Stack:
    """Start, watch and stop the service processes of one deployment."""

    def __init__(self, deployment: DeploymentConfig, services: list[ServiceSpec], *,
                 listen: list[str] | None = None, restart: bool = True, policy: RestartPolicy = RestartPolicy(),
                 start_timeout_s: float = 90.0, log_dir: Path | None = None,
                 extra_env: dict[str, str] | None = None,
                 on_router: Callable[[EmbeddedRouter], None] | None = None):
        self.deployment = deployment
        self.specs = list(services)
        self.listen, self.restart, self.policy = listen, restart, policy
        self.start_timeout_s = start_timeout_s
        self._tmp = tempfile.TemporaryDirectory(prefix="recompose-stack-")
        self.log_dir = Path(log_dir) if log_dir else Path(self._tmp.name)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.extra_env = extra_env or {}
        self.on_router = on_router
        """Called once the router is up, before any service starts (to watch from the first message)."""
        self.router: EmbeddedRouter | None = None
        self.processes: dict[str, subprocess.Popen] = {}
        self.restarts: dict[str, int] = {}
        """Restarts of each service so far."""
        self._restarted_at: dict[str, list[float]] = {}
        self._due: dict[str, float] = {}
        """When a dead service is to be spawned again (time.monotonic())."""
        self._health_seen: dict[str, float] = {}
        """When each service's last Health arrived, by label (time.monotonic())."""
        self._spawned_at: dict[str, float] = {}
        self.failures: dict[str, str] = {}
        """Services that stay down, by label, with why."""
        self._stopping = threading.Event()
        self._monitor: threading.Thread | None = None
        self._config_path = Path(self._tmp.name) / "deployment.json"

    # ------------------------------------------------------------ start

    def start(self) -> Stack:
        """Bring up the router and every service; raise StackError if one fails to come up."""
        for spec in self.specs:
            service_class(spec.name)  # fail before spawning anything if a name is wrong
        self.router = EmbeddedRouter(self.listen)
        if self.on_router is not None:
            self.on_router(self.router)
        transport = replace(self.deployment.transport, mode="client", connect=[self.router.endpoint],
                            listen=[])
        self.deployment = replace(self.deployment, transport=transport)
        self._config_path.write_text(json.dumps(to_dict(self.deployment)))
        for deployment in {spec.deployment.robot: spec.deployment for spec in self.specs if spec.deployment}.values():
            self._config_path_of(deployment.robot).write_text(json.dumps(to_dict(replace(deployment, transport=transport))))
        try:
            for index, spec in enumerate(self.specs):
                if spec.instance is None and not service_class(spec.name).per_robot:
                    spec.instance = f"w{index}"
                self._spawn(spec)
            self._wait_until_alive()
        except BaseException:
            self.stop()
            raise
        if self.policy.health_timeout_s > 0:
            self._health_labels = {self.health_key(spec): spec.label for spec in self.specs}
            self._listen_for_health(self.router.session)
            self.router.on_reopen(self._listen_for_health)
        self._monitor = threading.Thread(target=self._watch, name="stack-monitor", daemon=True)
        self._monitor.start()
        return self

    def _config_path_of(self, robot: str) -> Path:
        return self._config_path.with_name(f"deployment-{robot}.json")

    def _command(self, spec: ServiceSpec) -> list[str]:
        config = self._config_path_of(spec.deployment.robot) if spec.deployment else self._config_path
        command = [sys.executable, "-m", "services.app.cli", "run", spec.name, "--config", str(config)]
        return command + (["--instance", spec.instance] if spec.instance else [])

    def _robot_of(self, spec: ServiceSpec) -> str:
        return (spec.deployment or self.deployment).robot

    def _spawn(self, spec: ServiceSpec) -> None:
        env = {**os.environ, **self.extra_env, **spec.env}
        mode = "ab" if spec.label in self.processes else "wb"  # a restart appends to its first run's log
        log_file = open(self.log_dir / f"{spec.label}.log", mode)  # noqa: SIM115 - owned by the child
        process = subprocess.Popen(self._command(spec), env=env, stdout=log_file, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        log_file.close()
        self.processes[spec.label] = process
        self._spawned_at[spec.label] = time.monotonic()

    def health_key(self, spec: ServiceSpec) -> str:
        """The key ``spec``'s Health messages come on (see Service._health_instance)."""
        cls = service_class(spec.name)
        instance = f"{self._robot_of(spec)}-{spec.instance or '0'}" if cls.per_robot else spec.instance
        return keys.health(cls.name, instance)

    def _listen_for_health(self, session: zenoh.Session) -> None:
        """Watch every service's Health on ``session`` (the router's; again after it restarted)."""
        self._health_listener = session.declare_subscriber(f"{keys.ROOT}/health/**", self._on_health)

    def _on_health(self, sample: zenoh.Sample) -> None:
        label = self._health_labels.get(str(sample.key_expr))
        if label is not None:
            self._health_seen[label] = time.monotonic()

    def alive_key(self, spec: ServiceSpec) -> str:
        """The liveliness token that says ``spec`` is up."""
        if service_class(spec.name).per_robot:
            return keys.robot_alive(self._robot_of(spec), service_class(spec.name).name)
        return keys.worker_alive(service_class(spec.name).name, spec.instance)

    def _wait_until_alive(self) -> None:
        deadline = time.monotonic() + self.start_timeout_s
        waiting = {spec.label: self.alive_key(spec) for spec in self.specs}
        while waiting:
            for label in list(waiting):
                code = self.processes[label].poll()
                if code is not None:
                    raise StackError(f"{label} exited with code {code} while starting:\n{self.log_tail(label)}")
                if alive_now(self.router.session, waiting[label], timeout_s=0.3):
                    del waiting[label]
            if time.monotonic() > deadline:
                names = ", ".join(sorted(waiting))
                raise StackError(f"not alive after {self.start_timeout_s:.0f} s: {names}\n"
                                 + "\n".join(self.log_tail(n) for n in sorted(waiting)))
            if waiting:
                time.sleep(0.1)

    def log_tail(self, label: str, lines: int = 30) -> str:
        """The last lines a service wrote (for error messages)."""
        path = self.log_dir / f"{label}.log"
        text = path.read_text(errors="replace") if path.exists() else ""
        return f"--- {label} log ---\n" + "\n".join(text.splitlines()[-lines:])

    # ------------------------------------------------------------ watch

    def _watch(self) -> None:
        while not self._stopping.wait(0.2):
            for spec in self.specs:
                if self._stopping.is_set():
                    return
                self._supervise(spec)

    def _supervise(self, spec: ServiceSpec) -> None:
        """One look at one service: kill it when its Health is stale, restart it when it is dead."""
        label, policy, now = spec.label, self.policy, time.monotonic()
        process = self.processes.get(label)
        if process is None or label in self.failures:
            return
        if process.poll() is None:
            last = max(self._health_seen.get(label, -1e9), self._spawned_at.get(label, now))
            if policy.health_timeout_s > 0 and now - last > policy.health_timeout_s:
                log.warning("%s sent no Health for %.0f s (a stuck loop or a frozen process): killing it",
                            label, now - last)
                process.kill()
                process.wait()
            return
        if not self.restart:
            self._fail(label, f"exited with {process.returncode} and is not restarted")
            return
        if label not in self._due:
            recent = [t for t in self._restarted_at.get(label, []) if now - t < policy.window_s]
            if len(recent) >= policy.max_restarts:
                self._fail(label, f"exited with {process.returncode} after {len(recent)} restarts within "
                                  f"{policy.window_s:.0f} s: not restarted again")
                return
            self._due[label] = now + policy.delay_s(len(recent))
            log.warning("%s exited with %s; restart %d in %.1f s", label, process.returncode,
                        self.restarts.get(label, 0) + 1, self._due[label] - now)
        if now < self._due[label]:
            return
        del self._due[label]
        self._restarted_at.setdefault(label, []).append(now)
        self.restarts[label] = self.restarts.get(label, 0) + 1
        try:
            self._spawn(spec)
        except OSError as exc:
            self._fail(label, f"could not be spawned again: {exc}")

    def _fail(self, label: str, why: str) -> None:
        self.failures[label] = why
        log.error("%s %s", label, why)

    def pids(self) -> dict[str, int]:
        """Process id of each running service."""
        return {label: p.pid for label, p in self.processes.items() if p.poll() is None}

    # ------------------------------------------------------------ stop

    def stop(self, grace_s: float = 10.0) -> None:
        """Stop every service (SIGTERM, then SIGKILL after ``grace_s``) and the router."""
        self._stopping.set()
        if self._monitor is not None:
            self._monitor.join(timeout=2)
        if getattr(self, "_health_listener", None) is not None:
            self._health_listener.undeclare()
            self._health_listener = None
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for label, process in self.processes.items():
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s ignored SIGTERM; killing it", label)
                process.kill()
                process.wait()
        if self.router is not None:
            self.router.close()
            self.router = None

    def __enter__(self) -> Stack:
        return self.start()

    def close(self) -> None:
        """Stop everything and remove the stack's temporary files."""
        self.stop()
        self._tmp.cleanup()

    def __exit__(self, *exc_info: object) -> None:
        self.close()
