"""``recompose demo``: one full distributed scan of a simulated room on this machine (docs/architecture.md).

The runner is the only code that holds the ground truth. It builds (or loads) the room, starts
the router and every service as its own process through the launcher, watches the scan until
ScanDone with a live progress line, waits for the recorder's outputs, stops everything, and
scores the recomposition against the room with the metrics of ``sim.metrics`` into
``report.json``. A service that fails to start is a clear error and a non-zero exit, not a hang.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.config import DeploymentConfig, TransportConfig
from common.scene_spec import SceneSpec
from services.app.launcher import EmbeddedRouter, RestartPolicy, ServiceSpec, Stack, StackError
from services.app.monitor import ScanMonitor, ScanProgress
from services.app.registry import service_class

log = logging.getLogger(__name__)

STACK = ("capture", "fusion", "segmentation", "perception", "retrieval", "planner", "recorder")
"""The services of a scan, in start order (the same set docker-compose.yml runs)."""
ORACLE = "oracle"
"""The segmentation source that is the simulator's ground truth (through its error model)."""
OUTPUTS = ("recomposition.json", "scene.glb", "topdown.png", "recording.mcap")
"""What the recorder writes into the output directory."""
TRUTH_LOG = "sim_truth.jsonl"
"""The simulated base's true camera poses, beside the outputs (for the report's ATE only)."""
ROBOT_BRIDGES = ("none", "ros2")
"""How capture reaches the simulated robot: it runs the simulator itself, or talks ROS 2 messages
with the simulator running as its own robot process (services.app.sim_ros2)."""
SUPERVISION = RestartPolicy(health_timeout_s=180.0)
"""A scan's services are restarted when they die or their loop sends no Health for 3 minutes (the
longest handler, an expert call, takes a minute at most)."""


@dataclass
class DemoConfig:
    """One demo scan."""

    out: Path = Path("out/demo")
    """Output directory."""
    robot: str = "robot0"
    """Robot id (the namespace of its topics; robots scanning at once need their own)."""
    seed: int = 0
    """Room seed (and sensor-noise seed)."""
    scene: Path | None = None
    """A SceneSpec to scan instead of a generated room."""
    method: str = "ours"
    """Scanning/recomposition method (docs/architecture.md, Methods)."""
    max_views: int = 40
    """View budget."""
    listen: str | None = None
    """Endpoint the embedded router listens on (default: a free loopback port)."""
    catalog: Path | None = None
    """Catalog root (default: the cache dir; built when missing)."""
    renderer: str = "pybullet"
    """Simulator renderer (pybullet lit RGB, or raycast: faster)."""
    timeout_s: float = 1800.0
    """Give up on a scan after this long."""
    segmentation: str = "learned"
    """Where the masks come from: a preset of the segmentation expert ("learned", the trained network;
    "classical"), or "oracle": the simulator's own masks through its error model (ground truth, sim only)."""
    odometry_model: str = "drift"
    """The simulated base's odometry: "drift" (sim.odometry's error model) or "perfect" (the true motion)."""
    localisation: bool = True
    """Fusion registers frames against its map and corrects the drift (False: odometry as it is)."""
    robot_bridge: str = "none"
    """How capture reaches the simulated robot (ROBOT_BRIDGES): "none", capture runs the simulator (camera
    and base sim); "ros2", the simulator is a ROS 2 robot process (``recompose sim ros2``) and capture
    talks only ROS 2 messages with it (camera ros2, base ros2)."""
    workers: dict[str, int] = field(default_factory=lambda: {"segmentation": 1, "perception": 1, "retrieval": 1})
    """Expert worker processes per pool."""
    services: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Extra per-service config, merged over what the runner sets."""


def merged(base: dict, extra: dict) -> dict:
    """``base`` with ``extra`` merged over it, nested mappings key by key."""
    result = dict(base)
    for key, value in extra.items():
        result[key] = merged(result.get(key, {}), value) if isinstance(value, dict) else value
    return result


def prepare_room(config: DemoConfig, out: Path):
    """The catalog and the room to scan; the room's SceneSpec is saved beside the outputs."""
    from sim.catalog import open_catalog
    from sim.rooms import generate_room

    catalog = open_catalog(config.catalog)
    spec = SceneSpec.load(config.scene) if config.scene else generate_room(config.seed, catalog, split="test")
    spec_path = out / "scene_spec.json"
    spec.save(spec_path)
    return catalog, spec, spec_path


def deployment_for(config: DemoConfig, catalog_root: Path, spec_path: Path, out: Path) -> DeploymentConfig:
    """The deployment config every service of this scan reads."""
    from services.planner.methods import METHODS
    from sim.odometry import MODELS
    from sim.robot import RobotConfig

    if config.method not in METHODS or config.method == "recording":
        known = ", ".join(m for m in METHODS if m != "recording")
        raise ValueError(f"unknown method {config.method!r}; known: {known} (recording is scan-file's)")
    method = METHODS[config.method]
    if config.odometry_model not in MODELS:
        raise ValueError(f"unknown odometry model {config.odometry_model!r}; known: {', '.join(MODELS)}")
    if config.robot_bridge not in ROBOT_BRIDGES:
        raise ValueError(f"unknown robot bridge {config.robot_bridge!r}; known: {', '.join(ROBOT_BRIDGES)}")
    scan = f"{config.method}-{config.seed}-{int(time.time() * 1000)}"
    oracle = config.segmentation == ORACLE
    if oracle and config.robot_bridge != "none":
        raise ValueError("segmentation oracle needs the simulator's masks, which no ROS 2 robot publishes "
                         "(robot bridge ros2): use learned or classical")
    planner = {"method": config.method, "max_views": config.max_views, "catalog": str(catalog_root)}
    if config.robot_bridge == "ros2":
        # To capture this is a real base: held until an operator's start (the runner is the operator here),
        # its camera fixed (Ros2Base ignores a goal's pitch), so the planner looks around at the mount's tilt.
        body: dict[str, Any] = {"camera": "ros2", "base": "ros2", "safety": {"require_start": False}}
        planner["nbv"] = {"look_around": {"pitch_deg": RobotConfig().camera_pitch_deg}}
    else:
        body = {"sim": {"scene": str(spec_path), "seed": config.seed, "catalog": str(catalog_root),
                        "renderer": config.renderer, "masks": oracle, "truth_log": str(out / TRUTH_LOG),
                        "odometry": {"model": config.odometry_model}}}
    services = {
        "capture": {"checkpoint_dir": str(out / "state"), **body},
        "fusion": {"dense": bool(method.dense_fusion), "checkpoint_dir": str(out / "state"),
                   "segmentation": {"enabled": not oracle, "preset": "" if oracle else config.segmentation},
                   "localisation": {"enabled": config.localisation}},
        "retrieval": {"catalog_dir": str(catalog_root)},
        "planner": planner,
        "recorder": {"out_dir": str(out), "catalog": str(catalog_root)},
    }
    return DeploymentConfig(robot=config.robot, scan=scan, services=merged(services, config.services),
                            transport=TransportConfig())


def service_specs(segmentation: str, workers: dict[str, int]) -> list[ServiceSpec]:
    """The processes of a scan's stack: every service of STACK, ``workers[name]`` of each expert pool
    (no segmentation expert when the frames carry the oracle's masks)."""
    specs = []
    for name in STACK:
        if name == "segmentation" and segmentation == ORACLE:
            continue  # the frames carry the simulator's masks
        count = workers.get(name, 1)
        specs.extend(ServiceSpec(name, instance=f"w{i}") if name in workers else ServiceSpec(name)
                     for i in range(count))
    return specs


def _wait_for_outputs(out: Path, since: float, stack: Stack, recorder: str = "recorder",
                      timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready = [(out / name).exists() and (out / name).stat().st_mtime >= since for name in OUTPUTS[:3]]
        if all(ready):
            return
        time.sleep(0.2)
    raise StackError(f"the recorder did not write {', '.join(OUTPUTS[:3])} into {out}\n"
                     + stack.log_tail(recorder))


def iteration_progress(scorer, history: Path, progress: ScanProgress) -> list[dict[str, Any]]:
    """report.json's ``progress``: per iteration, the recomposition after it (recompositions.jsonl)
    scored like the last, with the views, DC and TC up to it (issue 18: curves against views and
    metres). An iteration without a recomposition is left out."""
    if not history.exists():
        return []
    views = {view.iteration: view for view in progress.views}
    rows = []
    for line in history.read_text().splitlines():
        entry = json.loads(line)
        iteration = int(entry["iteration"])
        if iteration not in views:
            continue
        view = views[iteration]
        figures = scorer.score(entry).figures
        rows.append({"iteration": iteration, "views": sum(v <= iteration for v in views),
                     "DC": view.odometry.distance_m,
                     "TC": (view.odometry.motion_s + progress.compute_s_until(iteration)) / 60.0,
                     **{name: figures[name] for name in ("CA", "PA", "GE")}})
    return sorted(rows, key=lambda row: row["iteration"])


def score(spec: SceneSpec, catalog, out: Path, progress: ScanProgress, wall_s: float) -> dict[str, Any]:
    """report.json: the paper's metrics (docs/metrics.md) for this scan."""
    from sim.metrics import RecompositionScorer, scanning_figures
    from sim.model_geometry import ModelGeometry
    from sim.trajectory_metrics import read_truth, trajectory_errors

    recomposition = json.loads((out / "recomposition.json").read_text())
    scorer = RecompositionScorer(spec, ModelGeometry(catalog))
    metrics = scorer.score(recomposition)
    truth = read_truth(out / TRUTH_LOG) if (out / TRUTH_LOG).exists() else []
    trajectory = trajectory_errors(truth, [progress.corrections[k] for k in sorted(progress.corrections)])
    next_best_views = max(0, len(progress.goals) - 1)  # goal 0 captures in place; it is no NBV
    scanning = scanning_figures(progress.meters, progress.motion_s, progress.compute_s, next_best_views)
    return {**scanning, "SC": progress.peak_pss_bytes / 1e9, **metrics.figures, **trajectory, "wall_s": wall_s,
            "views": len(progress.views), "compute_s": progress.compute_s, "motion_s": progress.motion_s,
            "done_reason": progress.done.reason if progress.done else "",
            "restarts": dict(progress.restarts), "scan_end_by_query": progress.scan_end_by_query,
            "recovered": {label: dict(counts) for label, counts in sorted(progress.recovered.items()) if counts},
            "trajectory": [[v.pose.x, v.pose.y, v.pose.yaw] for v in progress.views],
            "progress": iteration_progress(scorer, out / "recompositions.jsonl", progress),
            "peak_rss_mb": {k: v / 2**20 for k, v in sorted(progress.peak_rss_bytes.items())}}


def run_stack(deployment: DeploymentConfig, specs: list[ServiceSpec], out: Path, *, listen: str | None,
              timeout_s: float, on_progress: Callable[[ScanProgress], None] | None = None,
              on_router: Callable[[EmbeddedRouter], None] | None = None) -> ScanProgress:
    """Run one scan's stack until ScanDone and the recorder's outputs; its progress as watched.
    ``on_router`` is called once the router is up, before any service starts (e.g. to start the
    simulated ROS 2 robot capture connects to).

    Every service is its own process, restarted if it dies (at most three times); the scan fails
    with a StackError when one dies for good, the scan outlives ``timeout_s``, or the recorder
    writes nothing. Everything is stopped on the way out, whatever happened.
    """
    return run_scans([(deployment, out)], specs, listen=listen, timeout_s=timeout_s, on_progress=on_progress,
                     on_router=on_router)[0]


def run_scans(scans: list[tuple[DeploymentConfig, Path]], specs: list[ServiceSpec], *, listen: str | None,
              timeout_s: float, on_progress: Callable[[ScanProgress], None] | None = None,
              on_router: Callable[[EmbeddedRouter], None] | None = None) -> list[ScanProgress]:
    """:func:`run_stack` for scans of several robots at once on one stack: the first scan's
    deployment is the stack's, the others' per-robot services carry their own (``specs``), and
    every expert worker serves all. Each scan's progress, in order; ``on_progress`` sees the
    first's. A restart is counted in every scan's progress."""
    since = time.time()
    started = time.monotonic()
    monitors: list[ScanMonitor] = []

    def router_up(router: EmbeddedRouter) -> None:
        monitors.extend(ScanMonitor(router.endpoint, deployment.robot, deployment.scan) for deployment, _ in scans)
        if on_router is not None:
            on_router(router)

    stack = Stack(scans[0][0], specs, listen=[listen] if listen else None, restart=True, policy=SUPERVISION,
                  log_dir=scans[0][1] / "logs", on_router=router_up)
    try:
        stack.start()
        deadline = started + timeout_s
        done = [False] * len(monitors)
        while not all(done):
            pids = stack.pids()
            for index, monitor in enumerate(monitors):  # a finished scan's monitor keeps draining its inbox
                monitor.set_pids(pids)
                done[index] = monitor.poll(0.2 / len(monitors))
            if on_progress:
                on_progress(monitors[0].progress)
            if stack.failures:
                raise StackError("; ".join(f"{label} {why}" for label, why in stack.failures.items())
                                 + " (during the scan)\n" + "\n".join(stack.log_tail(f) for f in stack.failures))
            if time.monotonic() > deadline:
                raise StackError(f"the scan did not finish within {timeout_s:.0f} s")
        for monitor in monitors:
            monitor.drain()
        if on_progress:
            on_progress(monitors[0].progress)
        for index, ((deployment, out), monitor) in enumerate(zip(scans, monitors, strict=True)):
            _wait_for_outputs(out, since, stack, "recorder" if index == 0 else f"recorder@{deployment.robot}")
            monitor.progress.restarts = dict(stack.restarts)
    finally:
        for monitor in monitors:
            monitor.close()
        stack.close()
    return [monitor.progress for monitor in monitors]


def ros2_robot(config: DemoConfig, catalog_root: Path, spec_path: Path, out: Path):
    """The simulated room as a ROS 2 robot process (services.app.sim_ros2.RobotProcess), with the
    demo's seed, renderer and odometry model, its truth log beside the outputs."""
    from services.app.sim_ros2 import RobotProcess

    arguments = ["--scene", str(spec_path), "--seed", str(config.seed), "--catalog", str(catalog_root),
                 "--renderer", config.renderer, "--odometry-model", config.odometry_model,
                 "--truth-log", str(out / TRUTH_LOG)]
    return RobotProcess(arguments, namespace="", log_path=out / "logs" / "sim-ros2.log")


def _both(first: Callable[[EmbeddedRouter], None] | None,
          second: Callable[[EmbeddedRouter], None] | None) -> Callable[[EmbeddedRouter], None] | None:
    """One ``on_router`` callback calling ``first`` then ``second`` (either may be None)."""
    callbacks = [callback for callback in (first, second) if callback is not None]
    if len(callbacks) < 2:
        return callbacks[0] if callbacks else None
    return lambda router: [callback(router) for callback in callbacks] and None


def _prepared(config: DemoConfig):
    """The output directory, catalog, room, its saved SceneSpec and the deployment of one scan."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / TRUTH_LOG).unlink(missing_ok=True)  # a rerun into the same directory starts a new trajectory
    catalog, spec, spec_path = prepare_room(config, out)
    return out, catalog, spec, spec_path, deployment_for(config, catalog.root, spec_path, out)


def _report(config: DemoConfig, deployment: DeploymentConfig, spec: SceneSpec, catalog, out: Path,
            progress: ScanProgress, wall_s: float) -> dict[str, Any]:
    """The scan's report, written to ``out/report.json``."""
    report = {"method": config.method, "seed": config.seed, "scene": spec.name, "scan": deployment.scan,
              "robot": deployment.robot, "segmentation": config.segmentation, "odometry": config.odometry_model,
              "localisation": config.localisation, "robot_bridge": config.robot_bridge,
              **score(spec, catalog, out, progress, wall_s)}
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return report


def run_demo(config: DemoConfig, on_progress: Callable[[ScanProgress], None] | None = None,
             on_router: Callable[[EmbeddedRouter], None] | None = None) -> dict[str, Any]:
    """Run one scan end to end; returns the report (also written to ``out/report.json``).
    ``on_router`` is called with the embedded router once it is up, before any service starts (to
    watch the scan from its first message, or to restart the router mid-scan)."""
    out, catalog, spec, spec_path, deployment = _prepared(config)
    robot = ros2_robot(config, catalog.root, spec_path, out) if config.robot_bridge == "ros2" else None
    started = time.monotonic()
    try:
        progress = run_stack(deployment, service_specs(config.segmentation, config.workers), out, listen=config.listen,
                             timeout_s=config.timeout_s, on_progress=on_progress if robot is None else
                             robot.watching(on_progress), on_router=_both(robot.start if robot else None, on_router))
    finally:
        if robot is not None:
            robot.close()
    return _report(config, deployment, spec, catalog, out, progress, time.monotonic() - started)


def run_fleet(configs: list[DemoConfig], on_progress: Callable[[ScanProgress], None] | None = None
              ) -> list[dict[str, Any]]:
    """Several robots scanning at once, each its own room, on one router and one pool of each
    expert (the first scan's ``workers``): the scans run as one stack whose per-robot services
    (capture, fusion, planner, recorder) are each robot's own. Each scan's report, in order."""
    robots, outs = [c.robot for c in configs], [Path(c.out).resolve() for c in configs]
    if not configs or len(set(robots)) < len(robots) or len(set(outs)) < len(outs):
        raise ValueError(f"robots scanning at once need their own robot ids and output directories, got "
                         f"{robots} and {[str(o) for o in outs]}")
    for name in ("segmentation", "catalog", "renderer"):
        if len({getattr(c, name) for c in configs}) > 1:
            raise ValueError(f"robots scanning at once share the expert pools: give them one {name}")
    if any(c.robot_bridge != "none" for c in configs):
        raise ValueError("robots scanning at once run in the simulator (robot bridge none)")
    prepared = [_prepared(config) for config in configs]
    specs = service_specs(configs[0].segmentation, configs[0].workers)
    specs += [ServiceSpec(name, deployment=deployment) for *_, deployment in prepared[1:]
              for name in STACK if service_class(name).per_robot]
    started = time.monotonic()
    progresses = run_scans([(deployment, out) for out, *_, deployment in prepared], specs,
                           listen=configs[0].listen, timeout_s=max(c.timeout_s for c in configs),
                           on_progress=on_progress)
    wall_s = time.monotonic() - started
    return [_report(config, deployment, spec, catalog, out, progress, wall_s)
            for config, (out, catalog, spec, _, deployment), progress in zip(configs, prepared, progresses, strict=True)]
