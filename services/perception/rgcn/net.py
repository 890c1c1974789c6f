"""The relation-guided graph convolutional network, RGCN (paper §4.3, Fig. 5).

Three node encoders (object, wall, floor) map the nodes of :mod:`services.perception.rgcn.scene_graph`
to features of one width; one edge encoder embeds every edge (d, r, Δ). Each of ``rounds``
message-passing rounds has its own message network per edge type — OO, OW and OF, as Fig. 5
groups the subgraphs — taking (receiver, sender, edge) to a message and an attention logit;
messages of one type are averaged with a softmax over the senders (the floor is a single
sender), and the three are added to the object features (residual, then layer norm and a
feed-forward block). Messages flow into object nodes only: our layout comes from fusion and is
not refined here, and with OO edges fully connected the objects already talk to each other
directly. Everything is masked and symmetric in the objects, so the network is equivariant to
their order.

Two heads read the final object features: the pose head predicts a residual refinement of each
input OBB — Δ translation (graph frame, m), Δ yaw about +z (rad, applied about the box centre)
and Δ log-extents — through a last layer initialised to zero, so an untrained network returns its
input; the correlation head scores every object pair with a two-layer MLP of the sum of the two
objects' (projected) features and the pair's symmetrised edge embedding — symmetric in the pair
by construction — a logit whose sigmoid is the correlation confidence.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import torch
from torch import nn

from common.relations import yaw_rotation
from services.perception.rgcn.scene_graph import EDGE_DIM, FLOOR_DIM, WALL_DIM, GraphBatch, SceneGraphConfig


@dataclass
class RGCNConfig:
    """Sizes of the RGCN (the paper leaves them to its supplement; CPU-sized here)."""

    graph: SceneGraphConfig = field(default_factory=SceneGraphConfig)
    """The scene graph the network reads (fixes the object node size)."""
    hidden_dim: int = 128
    """Node feature width."""
    edge_dim: int = 32
    """Edge embedding width."""
    rounds: int = 3
    """Message-passing rounds."""

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RGCNConfig:
        values = dict(data)
        values["graph"] = SceneGraphConfig(**values.get("graph", {}))
        return cls(**values)


class RGCNOutput(NamedTuple):
    """Refined boxes (graph frame) and pairwise correlation logits."""

    center: torch.Tensor
    """(B, N, 3) refined centres."""
    rotation: torch.Tensor
    """(B, N, 3, 3) refined rotations."""
    extents: torch.Tensor
    """(B, N, 3) refined extents."""
    correlation_logit: torch.Tensor
    """(B, N, N) symmetric; sigmoid = correlation confidence."""


def mlp(*widths: int) -> nn.Sequential:
    """Linear layers of the given widths with SiLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for index, (width_in, width_out) in enumerate(zip(widths[:-1], widths[1:], strict=True)):
        layers.append(nn.Linear(width_in, width_out))
        if index < len(widths) - 2:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


def refine_boxes(center: torch.Tensor, rotation: torch.Tensor, extents: torch.Tensor,
                 residual: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Boxes (..., 3), (..., 3, 3), (..., 3) refined by residuals (..., 7): Δt (3), Δyaw, Δlog-extents (3)."""
    if residual.shape[-1] != 7 or residual.shape[:-1] != center.shape[:-1]:
        raise ValueError(f"residual: expected {tuple(center.shape[:-1]) + (7,)}, got {tuple(residual.shape)}")
    return (center + residual[..., :3], yaw_rotation(residual[..., 3]) @ rotation,
            extents * torch.exp(residual[..., 4:]))


def masked_softmax(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Softmax over the last axis restricted to ``valid`` entries; all zero where none is valid."""
    return torch.softmax(logits.masked_fill(~valid, -1e9), dim=-1) * valid


class MessageNetwork(nn.Module):
    """Messages of one edge type, pooled over the senders of each receiver.

    A two-layer MLP of (receiver, sender, edge) whose hidden layer also gives the attention
    logit. Its first layer is split into a receiver, a sender and an edge part (the same linear
    map on the concatenation), and its second layer — linear — is applied after the softmax
    pooling, which it commutes with; so only additions, the activation and the logit are paid
    per edge, and the cost stays close to linear in the number of edges.
    """

    def __init__(self, hidden_dim: int, edge_dim: int):
        super().__init__()
        self.receiver = nn.Linear(hidden_dim, hidden_dim)
        self.sender = nn.Linear(hidden_dim, hidden_dim, bias=False)
        self.edge = nn.Linear(edge_dim, hidden_dim, bias=False)
        self.attention = nn.Linear(hidden_dim, 1)
        self.output = nn.Linear(hidden_dim, hidden_dim)

    def forward(self, receiver: torch.Tensor, sender: torch.Tensor, edge: torch.Tensor,
                valid: torch.Tensor) -> torch.Tensor:
        """receiver (B, N, H), sender (B, S, H), edge (B, N, S, E), valid (B, N, S) -> pooled message (B, N, H)."""
        hidden = nn.functional.silu(self.receiver(receiver).unsqueeze(2) + self.sender(sender).unsqueeze(1)
                                    + self.edge(edge))
        weights = masked_softmax(self.attention(hidden)[..., 0], valid)
        pooled = (weights.unsqueeze(-1) * hidden).sum(dim=-2)
        return self.output(pooled) * valid.any(dim=-1, keepdim=True)


class MessageRound(nn.Module):
    """One round: OO, OW and OF messages added to the object features (Fig. 5)."""

    def __init__(self, hidden_dim: int, edge_dim: int):
        super().__init__()
        self.object_object = MessageNetwork(hidden_dim, edge_dim)
        self.object_wall = MessageNetwork(hidden_dim, edge_dim)
        self.object_floor = MessageNetwork(hidden_dim, edge_dim)
        self.norm_messages = nn.LayerNorm(hidden_dim)
        self.feed_forward = mlp(hidden_dim, 2 * hidden_dim, hidden_dim)
        self.norm_update = nn.LayerNorm(hidden_dim)

    def forward(self, objects: torch.Tensor, walls: torch.Tensor, floor: torch.Tensor, edges: dict[str, torch.Tensor],
                masks: dict[str, torch.Tensor]) -> torch.Tensor:
        update = (self.object_object(objects, objects, edges["oo"], masks["oo"])
                  + self.object_wall(objects, walls, edges["ow"], masks["ow"])
                  + self.object_floor(objects, floor.unsqueeze(1), edges["of"].unsqueeze(2), masks["of"]))
        objects = self.norm_messages(objects + update)
        return self.norm_update(objects + self.feed_forward(objects))


class RGCN(nn.Module):
    """The RGCN of Fig. 5 (module docstring)."""

    def __init__(self, config: RGCNConfig | None = None):
        super().__init__()
        self.config = config or RGCNConfig()
        hidden, edge = self.config.hidden_dim, self.config.edge_dim
        self.object_encoder = mlp(self.config.graph.object_dim, hidden, hidden)
        self.wall_encoder = mlp(WALL_DIM, hidden, hidden)
        self.floor_encoder = mlp(FLOOR_DIM, hidden, hidden)
        self.edge_encoder = mlp(EDGE_DIM, edge, edge)
        self.rounds = nn.ModuleList(MessageRound(hidden, edge) for _ in range(self.config.rounds))
        self.pose_head = mlp(2 * hidden, hidden, 7)
        nn.init.zeros_(self.pose_head[-1].weight)
        nn.init.zeros_(self.pose_head[-1].bias)
        self.pair_objects = nn.Linear(hidden, hidden)
        self.pair_edge = nn.Linear(edge, hidden, bias=False)
        self.correlation_head = nn.Linear(hidden, 1)

    def forward(self, batch: GraphBatch) -> RGCNOutput:
        if batch.object_nodes.shape[-1] != self.config.graph.object_dim:
            raise ValueError(f"object_nodes: expected (B, N, {self.config.graph.object_dim}), "
                             f"got {tuple(batch.object_nodes.shape)}")
        count = batch.object_mask.shape[1]
        not_self = ~torch.eye(count, dtype=torch.bool, device=batch.object_mask.device)
        masks = {"oo": batch.object_mask.unsqueeze(1) & batch.object_mask.unsqueeze(2) & not_self,
                 "ow": batch.object_mask.unsqueeze(2) & batch.wall_mask.unsqueeze(1),
                 "of": batch.object_mask.unsqueeze(2)}
        edges = {"oo": self.edge_encoder(batch.oo_edges), "ow": self.edge_encoder(batch.ow_edges),
                 "of": self.edge_encoder(batch.of_edges)}
        initial = self.object_encoder(batch.object_nodes)
        walls, floor = self.wall_encoder(batch.wall_nodes), self.floor_encoder(batch.floor_node)
        objects = initial
        for message_round in self.rounds:
            objects = message_round(objects, walls, floor, edges, masks)
        residual = self.pose_head(torch.cat([objects, initial], dim=-1))
        center, rotation, extents = refine_boxes(batch.center, batch.rotation, batch.extents, residual)
        pair_edge = (edges["oo"] + edges["oo"].transpose(1, 2)) / 2
        pair = self.pair_objects(objects)
        hidden = nn.functional.silu(pair.unsqueeze(2) + pair.unsqueeze(1) + self.pair_edge(pair_edge))
        correlation_logit = self.correlation_head(hidden)[..., 0]
        return RGCNOutput(center=center, rotation=rotation, extents=extents, correlation_logit=correlation_logit)


def parameter_count(network: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in network.parameters() if p.requires_grad)
