"""Replaying recorded scans through other expert presets, without rescanning (Table 3).

The paper's recomposition ablations change how objects are posed, related and retrieved, not
where the robot looks; so each is computed on the very scene states the ``ours`` scan fused.
The final SceneState is read back from the scan's MCAP recording and pushed through the
planner's :class:`Recomposer` with each method's presets, against real perception and
retrieval workers started by the launcher, and the result is scored against the room.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from common import keys
from common.codec import decode
from common.config import DeploymentConfig, TransportConfig
from common.messages import SceneState
from common.rpc import WorkerPool
from common.scene_spec import SceneSpec
from common.transport import open_session
from services.app.launcher import ServiceSpec, Stack
from services.recorder.recording import recorded_messages

log = logging.getLogger(__name__)


def final_scene_state(recording: Path) -> SceneState:
    """The last SceneState of a scan's recording (its first segment; the later segments a restarted
    recorder wrote are read too), ValueError if there is none."""
    last = None
    for message in recorded_messages(recording):
        if message.topic.endswith("/" + keys.FUSION_STATE):
            last = message.payload
    if last is None:
        raise ValueError(f"{recording} holds no {keys.FUSION_STATE} message")
    return decode(last, SceneState)


def replay_ablations(out: Path, seeds: list[int], methods: tuple[str, ...], catalog_root: Path | None) -> None:
    """Write ``out/replay/<method>/seed-<n>.json`` for every ``ours`` scan and method not done yet.

    A replay in which an expert failed (say, a preset whose weights are not installed) is logged
    and left unwritten, so it is retried by the next evaluation rather than scored.
    """
    from services.planner.methods import METHODS
    from services.planner.recomposer import Recomposer, RecomposerConfig
    from services.recorder.exports import recomposition_json
    from sim.catalog import open_catalog
    from sim.metrics import recomposition_metrics
    from sim.model_geometry import ModelGeometry

    todo = [(seed, method) for seed in seeds for method in methods
            if (Path(out) / "scans" / "ours" / f"seed-{seed}" / "recording.mcap").exists()
            and not (Path(out) / "replay" / method / f"seed-{seed}.json").exists()]
    if not todo:
        return
    catalog = open_catalog(catalog_root)
    geometry = ModelGeometry(catalog)
    deployment = DeploymentConfig(robot="replay", scan="replay",
                                  services={"retrieval": {"catalog_dir": str(catalog.root)}})
    specs = [ServiceSpec("perception", instance="w0"), ServiceSpec("retrieval", instance="w0")]
    with Stack(deployment, specs, restart=True, log_dir=Path(out) / "replay" / "logs") as stack:
        session = open_session(TransportConfig(connect=[stack.router.endpoint]))
        perception = WorkerPool(session, "perception", timeout_s=120)
        retrieval = WorkerPool(session, "retrieval", timeout_s=300)
        try:
            perception.wait_for_workers(1, timeout_s=60)
            retrieval.wait_for_workers(1, timeout_s=60)
            for seed, method in todo:
                scan = Path(out) / "scans" / "ours" / f"seed-{seed}"
                state = final_scene_state(scan / "recording.mcap")
                spec = SceneSpec.load(scan / "scene_spec.json")
                step = Recomposer(perception, retrieval, METHODS[method], RecomposerConfig()).update(state)
                if step.failures:  # e.g. a preset without weights here: not the ablation, so not scored
                    log.warning("not scoring %s on seed %d: %s", method, seed, "; ".join(step.failures))
                    continue
                figures = recomposition_metrics(spec, recomposition_json(step.recomposition), geometry).figures
                target = Path(out) / "replay" / method / f"seed-{seed}.json"
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(json.dumps({"method": method, "seed": seed, "iteration": state.iteration,
                                              **figures}, indent=1))
                log.info("replayed %s on seed %d: PA %s", method, seed, figures.get("PA"))
        finally:
            perception.close()
            retrieval.close()
            session.close()
