"""The scanning and recomposition methods (paper §6.4-6.5; docs/architecture.md), as presets in one registry.

A :class:`Method` says which next-best-view strategy the planner runs, which implementation each
expert uses (the ``preset`` of its requests: "" = the worker's best, "classical", ablation names)
and which interest points exist. The planner config names a method; the demo runner also reads
``dense_fusion`` to configure fusion (the coverage baseline keeps a dense TSDF, paper Table 2).
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Method:
    """One method: NBV strategy, expert presets and interest-point switches."""

    nbv: str = "relation"
    """Next-best-view strategy: "relation" (paper §5), "frontier" (explore_lite-style),
    "coverage" (AsyncScan-style), "random" (random reachable views) or "recording" (none: a
    recording's views in order, scan-file)."""
    pose_preset: str = ""
    """Preset of pose requests."""
    relate_preset: str = ""
    """Preset of relate requests."""
    retrieve_preset: str = ""
    """Preset of retrieve requests."""
    relate: bool = True
    """Run the relation-guided optimisation (False: w/o Opt, boxes straight from pose)."""
    layout_in_relate: bool = True
    """Send the room layout to relate (False: w/o Layout)."""
    object_points: bool = True
    """Make object interest points (False: w/o OP)."""
    relation_points: bool = True
    """Make relation interest points (False: w/o RP)."""
    explicit_relations: bool = False
    """Relation confidences from Eq. 9 on the current boxes instead of the predicted correlations (with ER)."""
    dense_fusion: bool = False
    """Fusion also integrates a dense TSDF (what a reconstruction-oriented scanner keeps)."""


OURS = Method()
CLASSICAL = Method(pose_preset="classical", relate_preset="classical", retrieve_preset="classical")

METHODS: dict[str, Method] = {
    "ours": OURS,
    "classical": CLASSICAL,
    "frontier": replace(OURS, nbv="frontier", object_points=False, relation_points=False),
    "coverage": replace(OURS, nbv="coverage", object_points=False, relation_points=False, dense_fusion=True),
    "random": replace(OURS, nbv="random", object_points=False, relation_points=False),
    "no-layout": replace(OURS, layout_in_relate=False),
    "no-pose-weight": replace(OURS, pose_preset="no-pose-weight"),
    "no-opt": replace(OURS, relate=False, relation_points=False),
    "no-geo": replace(OURS, retrieve_preset="no-geo"),
    "no-object-points": replace(OURS, object_points=False),
    "no-relation-points": replace(OURS, relation_points=False),
    "explicit-relations": replace(OURS, explicit_relations=True),
    "recording": replace(OURS, nbv="recording", object_points=False, relation_points=False),
}
"""Method name (``--method``) -> preset."""


NBV_ABLATIONS = ("no-object-points", "no-relation-points", "explicit-relations")
"""The ablations of the next-best view's interest points (paper Table 4)."""


def method_named(name: str) -> Method:
    """The method called ``name`` (ValueError listing the known ones)."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(METHODS)}")
    return METHODS[name]
