"""The amodal object-pose network (paper §4.2, Fig. 4), sized for CPU.

P0 (n normalised points of one object's partial scan, world-aligned axes) -> a PointNet rotation
head predicts a 6D rotation (Zhou et al. 2019, Gram-Schmidt) R mapping P0 into the canonical
space, P1 = R P0 -> a point-transformer encoder (set abstraction to tokens, then vector-attention
blocks with relative position encoding over kNN, Zhao et al. 2021) -> global shape feature f -> a
3-layer MLP predicts the complete shape's axis-aligned box A in canonical space (as margins beyond
the observed points' extent, giving centre offset and size), and a FoldingNet decoder (Yang et
al. 2018) the completed shape C (training only). The world OBB is A rotated back by R^T
(:mod:`services.perception.pose.infer`).

Gravity: objects in our rooms stand upright and fusion's clouds are z-up, so by default the
rotation head predicts a yaw: a 2D heading (u, v) embedded in 6D as the columns (u, v, 0),
(-v, u, 0) before the same Gram-Schmidt, composed with the best of four scored quarter turns
(:class:`RotationHead`); tilt cannot be mispredicted (``gravity_aligned=False`` regresses the
full 6D). Besides P0 the
heads receive the floor height in normalised coordinates, so a floor-standing object's box can
reach the floor where its bottom is unseen. Dimensions are the CPU defaults (n = 1024, 128
tokens); ``PoseNetConfig(n_points=2048, ...)`` is the paper's input size for a GPU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn


@dataclass
class PoseNetConfig:
    """Sizes of the pose network (paper §4.2: n = 2048 on a GPU; CPU defaults here)."""

    n_points: int = 1024
    """Input points after farthest-point sampling (the paper's n; 2048 in the paper)."""
    gravity_aligned: bool = True
    """Predict a heading about +z only (2D embedded in 6D); False predicts a full 6D rotation."""
    rotation_points: int = 512
    """Leading (FPS-prefix) points the rotation head sees; a heading needs no more on a CPU."""
    rotation_widths: tuple[int, ...] = (64, 128, 256)
    """Shared-MLP widths of the PointNet rotation head."""
    n_tokens: int = 128
    """Set-abstraction centres (tokens) the encoder abstracts the points to."""
    group_size: int = 16
    """Points grouped around each token centre (kNN)."""
    token_dim: int = 64
    """Channels of the first transformer stage."""
    n_blocks: int = 2
    """Point-transformer blocks of the first stage."""
    n_coarse_tokens: int = 32
    """Tokens of the second stage (a transition-down set abstraction)."""
    coarse_dim: int = 128
    """Channels of the second transformer stage."""
    attention_neighbours: int = 12
    """kNN of each token in the vector attention."""
    feature_dim: int = 256
    """Global shape feature f (also served as the object's shape feature)."""
    completion_grid: int = 24
    """FoldingNet grid side; the completion has completion_grid² points."""
    fold_width: int = 128
    """Hidden width of the FoldingNet folds."""


class PoseNetOutput(NamedTuple):
    rotation: torch.Tensor
    """(B, 3, 3) R, the local frame of P0 -> canonical frame (P1 = R P0)."""
    residual_rotation: torch.Tensor | None
    """(B, 3, 3) R before the quarter turns (gravity mode, see RotationHead), else None."""
    quadrant_logits: torch.Tensor | None
    """(B, 4) quarter-turn scores (gravity mode), else None."""
    canonical_points: torch.Tensor
    """(B, N, 3) P1."""
    box_center: torch.Tensor
    """(B, 3) centre of the predicted AABB A, canonical normalised frame."""
    box_size: torch.Tensor
    """(B, 3) full side lengths of A (x width, y depth, z height), normalised units."""
    feature: torch.Tensor
    """(B, F) global shape feature f."""
    completion: torch.Tensor | None
    """(B, M, 3) completed shape C in canonical space, or None when not asked for."""


def rotation_from_6d(six_d: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) whose first two columns are Gram-Schmidt of ``six_d`` (..., 6).

    Zhou et al. 2019: columns b1 = a1/|a1|, b2 = normalise(a2 - (b1.a2) b1), b3 = b1 x b2.
    """
    if six_d.shape[-1] != 6:
        raise ValueError(f"expected (..., 6), got {tuple(six_d.shape)}")
    a1, a2 = six_d[..., :3], six_d[..., 3:]
    b1 = nn.functional.normalize(a1, dim=-1, eps=1e-8)
    b2 = nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def heading_to_6d(heading: torch.Tensor) -> torch.Tensor:
    """The 6D embedding (..., 6) of a 2D heading (..., 2) (u, v): columns (u, v, 0), (-v, u, 0)."""
    if heading.shape[-1] != 2:
        raise ValueError(f"expected (..., 2), got {tuple(heading.shape)}")
    u, v = heading[..., 0], heading[..., 1]
    zero = torch.zeros_like(u)
    return torch.stack([u, v, zero, -v, u, zero], dim=-1)


def knn_indices(queries: torch.Tensor, points: torch.Tensor, k: int) -> torch.Tensor:
    """Indices (B, Q, k) of the ``k`` nearest ``points`` (B, N, 3) of each query (B, Q, 3)."""
    if queries.shape[-1] != 3 or points.shape[-1] != 3 or queries.shape[0] != points.shape[0]:
        raise ValueError(f"expected (B, Q, 3) and (B, N, 3), got {tuple(queries.shape)} and {tuple(points.shape)}")
    with torch.no_grad():
        return torch.cdist(queries, points).topk(k, dim=-1, largest=False).indices


def gather_rows(values: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """``values`` (B, N, C) at ``indices`` (B, ...) -> (B, ..., C)."""
    batch = values.shape[0]
    flat = indices.reshape(batch, -1)
    picked = torch.gather(values, 1, flat[..., None].expand(-1, -1, values.shape[-1]))
    return picked.reshape(*indices.shape, values.shape[-1])


def mlp(widths: tuple[int, ...], final_activation: bool = True) -> nn.Sequential:
    """Linear layers of ``widths`` with LayerNorm + ReLU between (and after, if ``final_activation``)."""
    layers: list[nn.Module] = []
    for index, (width_in, width_out) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        layers.append(nn.Linear(width_in, width_out))
        if final_activation or index < len(widths) - 2:
            layers += [nn.LayerNorm(width_out), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def quarter_turns(quadrant: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) about +z by -quadrant * 90° (quadrant: integer tensor (...))."""
    angle = -quadrant.to(torch.get_default_dtype()) * (math.pi / 2)
    cos, sin, zero, one = torch.cos(angle), torch.sin(angle), torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack([torch.stack([cos, -sin, zero], -1), torch.stack([sin, cos, zero], -1),
                        torch.stack([zero, zero, one], -1)], -2)


class RotationPrediction(NamedTuple):
    rotation: torch.Tensor
    """(B, 3, 3) R, local frame -> canonical frame."""
    residual: torch.Tensor | None
    """(B, 3, 3) the yaw regressed through the 6D embedding, before the quarter turns (gravity mode)."""
    quadrant_logits: torch.Tensor | None
    """(B, 4) scores of the quarter turns (gravity mode); R = Rz(-argmax * 90°) residual."""


class RotationHead(nn.Module):
    """PointNet (shared MLP + max-pool + MLP) predicting the rotation R of P0 (Fig. 4, left).

    Gravity mode: in the footprint-aligned local frame an object's heading is a quarter turn (which
    side is its front) plus a small correction. An L2-regressed heading averages the turns of an
    ambiguous front into a diagonal, which ruins the box, so the head scores the four quarter
    turns and regresses the correction as a 2D heading embedded in 6D (Gram-Schmidt), and R is
    the best-scored turn composed with the correction. Otherwise it regresses a full 6D rotation.
    """

    def __init__(self, config: PoseNetConfig):
        super().__init__()
        self.gravity_aligned, self.n_points = config.gravity_aligned, config.rotation_points
        self.point_mlp = mlp((3, *config.rotation_widths))
        width = config.rotation_widths[-1]
        self.head = mlp((width, width // 2, 6), final_activation=False)
        with torch.no_grad():  # start near the identity so early canonical points are the input
            self.head[-1].bias.copy_(torch.tensor([1.0, 0.0, 0, 0, 0, 0] if config.gravity_aligned
                                                  else [1.0, 0, 0, 0, 1, 0]))

    def forward(self, points: torch.Tensor) -> RotationPrediction:
        raw = self.head(self.point_mlp(points[:, :self.n_points]).amax(dim=1))
        if not self.gravity_aligned:
            return RotationPrediction(rotation_from_6d(raw), None, None)
        residual = rotation_from_6d(heading_to_6d(raw[:, :2]))
        logits = raw[:, 2:]
        return RotationPrediction(quarter_turns(logits.argmax(dim=1)) @ residual, residual, logits)


class SetAbstraction(nn.Module):
    """FPS centres + kNN grouping + shared MLP on (relative xyz, features) + max-pool (PointNet++).

    The centres are the first ``n_centres`` points: inputs come in nested farthest-point order
    (:func:`services.perception.pose.input.nested_fps_order`), so every prefix is an FPS sample.
    """

    def __init__(self, n_centres: int, group_size: int, in_dim: int, out_dim: int):
        super().__init__()
        self.n_centres, self.group_size = n_centres, group_size
        self.point_mlp = mlp((in_dim + 3, out_dim // 2, out_dim))

    def forward(self, xyz: torch.Tensor, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if xyz.shape[1] < self.n_centres:
            raise ValueError(f"expected >= {self.n_centres} points, got {xyz.shape[1]}")
        centres = xyz[:, :self.n_centres]
        groups = knn_indices(centres, xyz, self.group_size)
        relative = gather_rows(xyz, groups) - centres[:, :, None]
        grouped = torch.cat([relative, gather_rows(features, groups)], dim=-1)
        return centres, self.point_mlp(grouped).amax(dim=2)


class PointTransformerBlock(nn.Module):
    """Vector self-attention over each token's kNN with relative position encoding (Zhao et al.).

    y_i = sum_j softmax_j(gamma(phi(x_i) - psi(x_j) + delta_ij)) * (alpha(x_j) + delta_ij), with
    delta_ij = theta(p_i - p_j); as in the authors' implementation theta is 3 -> 3 -> C and gamma
    gives C / share weights, each shared by ``share`` channels. A residual block.
    """

    def __init__(self, dim: int, neighbours: int, share: int = 8):
        super().__init__()
        if dim % share:
            raise ValueError(f"dim {dim} must be a multiple of share {share}")
        self.neighbours, self.share = neighbours, share
        self.linear_in, self.linear_out = nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.query, self.key, self.value = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)
        self.position = nn.Sequential(nn.Linear(3, 3), nn.LayerNorm(3), nn.ReLU(inplace=True), nn.Linear(3, dim))
        self.attention = nn.Sequential(nn.LayerNorm(dim), nn.ReLU(inplace=True), nn.Linear(dim, dim // share),
                                       nn.LayerNorm(dim // share), nn.ReLU(inplace=True),
                                       nn.Linear(dim // share, dim // share))
        self.norm = nn.LayerNorm(dim)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        neighbours = knn_indices(xyz, xyz, min(self.neighbours, xyz.shape[1]))
        hidden = self.linear_in(features)
        query, key, value = self.query(hidden), self.key(hidden), self.value(hidden)
        delta = self.position(xyz[:, :, None] - gather_rows(xyz, neighbours))
        weights = torch.softmax(self.attention(query[:, :, None] - gather_rows(key, neighbours) + delta), dim=2)
        batch, count, k, dim = delta.shape
        messages = (gather_rows(value, neighbours) + delta).view(batch, count, k, self.share, dim // self.share)
        attended = (messages * weights[:, :, :, None]).sum(dim=2).reshape(batch, count, dim)
        return torch.relu(self.norm(features + self.linear_out(attended)))


class PointTransformerEncoder(nn.Module):
    """P1 -> tokens (set abstraction) -> transformer blocks -> coarser tokens -> block -> f."""

    def __init__(self, config: PoseNetConfig):
        super().__init__()
        self.embed = SetAbstraction(config.n_tokens, config.group_size, 3, config.token_dim)
        self.blocks = nn.ModuleList(PointTransformerBlock(config.token_dim, config.attention_neighbours)
                                    for _ in range(config.n_blocks))
        self.down = SetAbstraction(config.n_coarse_tokens, config.attention_neighbours, config.token_dim,
                                   config.coarse_dim)
        self.coarse_block = PointTransformerBlock(config.coarse_dim, config.attention_neighbours)
        self.out = mlp((2 * config.coarse_dim, config.feature_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        xyz, features = self.embed(points, points)
        for block in self.blocks:
            features = block(xyz, features)
        xyz, features = self.down(xyz, features)
        features = self.coarse_block(xyz, features)
        return self.out(torch.cat([features.amax(dim=1), features.mean(dim=1)], dim=-1))


class BoxHead(nn.Module):
    """3 MLP layers: (f, floor height) -> the AABB A as margins beyond the observed extent.

    The complete shape's box holds the observed points (up to segmentation noise), so the head
    predicts how far each of A's six faces lies beyond the canonical points' own box (negative
    where stray points widen it); A's centre offset and size follow. It starts at the observed box.
    """

    def __init__(self, config: PoseNetConfig):
        super().__init__()
        self.layers = mlp((config.feature_dim + 1, 256, 128, 6), final_activation=False)
        with torch.no_grad():
            self.layers[-1].weight.mul_(0.1)
            self.layers[-1].bias.zero_()

    def forward(self, conditioned: torch.Tensor, canonical: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        margins = self.layers(conditioned)
        low = canonical.amin(dim=1) - margins[:, :3]
        high = canonical.amax(dim=1) + margins[:, 3:]
        return (low + high) / 2, (high - low).clamp(min=1e-3)


class FoldingDecoder(nn.Module):
    """FoldingNet: two folds of a 2D grid conditioned on the feature into the completed shape."""

    def __init__(self, config: PoseNetConfig):
        super().__init__()
        side = torch.linspace(-1.0, 1.0, config.completion_grid)
        self.register_buffer("grid", torch.stack(torch.meshgrid(side, side, indexing="ij"), -1).reshape(-1, 2))
        width, conditioned = config.fold_width, config.feature_dim + 1
        # First layers split into a per-object and a per-point part (the same linear map on the
        # concatenation), so the feature is projected once per object, not once per grid point.
        self.fold1_feature, self.fold1_point = nn.Linear(conditioned, width), nn.Linear(2, width, bias=False)
        self.fold1 = mlp((width, width // 2, 3), final_activation=False)
        self.fold2_feature, self.fold2_point = nn.Linear(conditioned, width), nn.Linear(3, width, bias=False)
        self.fold2 = mlp((width, width // 2, 3), final_activation=False)

    def forward(self, conditioned: torch.Tensor) -> torch.Tensor:
        hidden = torch.relu(self.fold1_feature(conditioned)[:, None] + self.fold1_point(self.grid)[None])
        folded = self.fold1(hidden)
        hidden = torch.relu(self.fold2_feature(conditioned)[:, None] + self.fold2_point(folded))
        return folded + self.fold2(hidden)


class PoseNet(nn.Module):
    """Fig. 4: rotation head -> canonical P1 -> encoder -> f -> AABB (+ completion in training)."""

    def __init__(self, config: PoseNetConfig | None = None):
        super().__init__()
        self.config = config or PoseNetConfig()
        self.rotation_head = RotationHead(self.config)
        self.encoder = PointTransformerEncoder(self.config)
        self.box_head = BoxHead(self.config)
        self.completion_head = FoldingDecoder(self.config)

    def forward(self, points: torch.Tensor, floor_height: torch.Tensor, complete: bool = False) -> PoseNetOutput:
        """``points`` (B, N, 3) normalised P0; ``floor_height`` (B,) floor z in the same frame."""
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points: expected (B, N, 3), got {tuple(points.shape)}")
        if floor_height.shape != points.shape[:1]:
            raise ValueError(f"floor_height: expected ({points.shape[0]},), got {tuple(floor_height.shape)}")
        rotation, residual, logits = self.rotation_head(points)
        canonical = points @ rotation.transpose(1, 2)
        feature = self.encoder(canonical)
        conditioned = torch.cat([feature, floor_height[:, None]], dim=-1)
        center, size = self.box_head(conditioned, canonical)
        completion = self.completion_head(conditioned) if complete else None
        return PoseNetOutput(rotation, residual, logits, canonical, center, size, feature, completion)


def parameter_count(model: nn.Module) -> int:
    """Trainable parameters of ``model``."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
