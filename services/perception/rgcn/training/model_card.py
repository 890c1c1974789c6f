"""The RGCN model card: what the shipped weights were trained on and how well they do.

Written by ``recompose train rgcn`` beside the weights file as ``RGCN_MODEL_CARD.md``, from the
training record stored in the weights' metadata, so the card and the weights cannot disagree.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

MODEL_CARD_NAME = "RGCN_MODEL_CARD.md"


def _row(name: str, figures: dict[str, float]) -> str:
    correlation = f"{figures['correlation_mae']:.3f}" if "correlation_mae" in figures else "—"
    return (f"| {name} | {figures['pa']:.3f} | {figures['overlap']:.4f} | {figures['floating_m'] * 100:.2f} | "
            f"{correlation} |")


def model_card_text(record: dict[str, Any], weights_name: str) -> str:
    """The card's markdown for a training record (see :func:`services.perception.rgcn.training.train.train_rgcn`)."""
    loss, noise, net = record["loss"], record["noise"], record["network"]
    lines = [
        "# RGCN — relation-guided graph network (paper §4.3)",
        "",
        f"Weights: `{weights_name}` ({record['parameters']:,} parameters, torch {record['torch']}). "
        "Reproduce with `recompose train rgcn`.",
        "",
        "## Data",
        f"- Training: {record['train_rooms']} train-split rooms of `{record['data']}` "
        f"(scene-graph dataset seed {record['dataset_parameters']['seed']}, catalog `{record['catalog_hash']}`); "
        f"every sample draws fresh box noise (translation σ {noise['translation_std_m']} m per axis, yaw σ "
        f"{noise['yaw_std_deg']}°, log-scale σ {noise['scale_std']} per axis) and turns the room about +z at random.",
        f"- Held out: {record['held_out_rooms']} test-split rooms ({record['held_out_objects']} objects) of "
        f"`{record['held_out']}` with the dataset's stored noisy boxes (catalog `{record['held_out_catalog_hash']}`).",
        f"- Shape feature: {record['shape_feature']}; the category one-hot of the segmenter's label.",
        "",
        "## Architecture (paper Fig. 5)",
        f"Three node encoders (object {record['object_dim']}, wall 18 and floor 19 inputs -> {net['hidden_dim']}, "
        f"two-layer MLPs), one edge encoder (d, r, Δ, relative heading: 7 -> {net['edge_dim']}), {net['rounds']} "
        "message-passing rounds, each with its own OO, OW and OF message networks (attention-pooled over the "
        "senders, added to the object features, layer norm, feed-forward); a pose head on the final and initial "
        "object features predicting Δ translation, Δ yaw and Δ log-extents through a zero-initialised last layer "
        "(an untrained network returns its input), and a symmetric correlation head on object pairs.",
        "",
        "## Training",
        f"- {record['steps']} AdamW steps of {record['batch_size']} rooms, {record['train_time_s'] / 60:.1f} min on "
        f"{record['threads']} CPU thread(s) of a shared {record['cpu_count']}-core machine, seed {record['seed']}"
        f"{' (resumed)' if record['resumed'] else ''}.",
        f"- Loss: Eq. 4 with ω_v {loss['overlap_weight']}, ω_f {loss['support_weight']}, ω_w {loss['wall_weight']}, "
        f"ω_c {loss['correlation_weight']} (the paper's), plus an L1 corner data term with ω_d "
        f"{loss['corner_weight']} (mean absolute error of the 8 corners against ground truth, metres). Eq. 4 alone "
        "is minimised by any collision-free, supported, wall-aligned arrangement and pushes boxes apart and down "
        "wherever the objects really are; the corner term ties the refinement to the room. At the ground truth "
        "the Eq. 4 terms vanish, so they and the data term agree at the optimum; ω_d = 1 makes the data term's "
        "gradient (constant per corner coordinate) about as large as the support term's on metre-scale errors, "
        "and leaves Eq. 4's own weights as the paper has them.",
        "",
        "## Held-out figures",
        "PA: fraction of objects with TE, RE, SE ≤ 0.2 against their own ground truth (categories not judged); "
        "overlap: mean over objects of the largest soft IoU with another box; floating: mean accumulated support "
        "distance (Eq. 3) along the ground-truth support relations; correlation error: mean absolute difference of "
        "the correlation confidences from Eq. 9 on the ground-truth boxes (the classical optimisation reports Eq. 9 "
        "on its refined boxes, the RGCN its correlation head).",
        "",
        "| boxes | PA | overlap IoU | floating (cm) | correlation error |",
        "|---|---|---|---|---|",
        _row("input (noisy)", record["held_out_before"]),
        _row("classical optimisation", record["held_out_classical"]),
        _row("RGCN", record["held_out_after"]),
        "",
        "## Use",
        "The perception worker serves it as the `learned` preset's `relate` (a request's preset \"\" picks it when "
        "this file is installed). It reads the shape features it was trained on — the classical pose's occupancy "
        "descriptor, which the learned pose presets also send (computed in the network's box); a request "
        "carrying other features (e.g. the pose network's f) is answered by the classical optimisation "
        "instead, and the reply says `implementation: classical`. Train on the other feature "
        "(`RGCNConfig.graph.feature_dim` and the data's features) to serve it.",
        "",
    ]
    return "\n".join(lines)


def write_rgcn_model_card(weights: Path | str, record: dict[str, Any]) -> Path:
    """Write the card beside ``weights``; returns its path."""
    weights = Path(weights)
    path = weights.parent / MODEL_CARD_NAME
    path.write_text(model_card_text(record, weights.name))
    return path
