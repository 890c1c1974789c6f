"""The pose network (services/perception/pose/net.py): 6D rotations, kNN helpers, forward pass."""

from __future__ import annotations

import math

import pytest
import torch

from services.perception.pose.net import (
    PoseNet,
    PoseNetConfig,
    gather_rows,
    heading_to_6d,
    knn_indices,
    parameter_count,
    quarter_turns,
    rotation_from_6d,
)


def test_rotation_from_6d_is_orthonormal_with_det_1():
    six_d = torch.randn(200, 6, generator=torch.Generator().manual_seed(0))
    rotation = rotation_from_6d(six_d)
    eye = torch.eye(3).expand(200, 3, 3)
    assert torch.allclose(rotation.transpose(1, 2) @ rotation, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(rotation), torch.ones(200), atol=1e-5)
    # the first column is the normalised first 3-vector (Gram-Schmidt keeps its direction)
    assert torch.allclose(rotation[:, :, 0], six_d[:, :3] / six_d[:, :3].norm(dim=1, keepdim=True), atol=1e-6)


def test_rotation_from_6d_rejects_other_shapes():
    with pytest.raises(ValueError, match=r"expected \(\.\.\., 6\)"):
        rotation_from_6d(torch.zeros(4, 5))


def test_heading_embedding_gives_the_yaw_rotation():
    angle = 0.7
    rotation = rotation_from_6d(heading_to_6d(torch.tensor([[3 * math.cos(angle), 3 * math.sin(angle)]])))[0]
    expected = torch.tensor([[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0], [0, 0, 1]])
    assert torch.allclose(rotation, expected, atol=1e-6)


def test_knn_and_gather_on_a_line():
    points = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [3, 0, 0], [6, 0, 0]]])
    neighbours = knn_indices(torch.tensor([[[2.9, 0, 0]]]), points, 2)
    assert neighbours.tolist() == [[[2, 1]]]
    assert gather_rows(points, neighbours)[0, 0, :, 0].tolist() == [3.0, 1.0]


@pytest.mark.parametrize("gravity_aligned", [True, False])
def test_forward_shapes_and_canonical_points(tiny_pose_configs, gravity_aligned):
    net_config, _ = tiny_pose_configs
    net_config.gravity_aligned = gravity_aligned
    torch.manual_seed(0)
    model = PoseNet(net_config)
    points = torch.randn(3, net_config.n_points, 3) * 0.4
    output = model(points, torch.full((3,), -0.5), complete=True)
    assert output.rotation.shape == (3, 3, 3)
    assert torch.allclose(torch.linalg.det(output.rotation), torch.ones(3), atol=1e-5)
    assert torch.allclose(output.canonical_points, points @ output.rotation.transpose(1, 2), atol=1e-6)
    assert output.box_center.shape == output.box_size.shape == (3, 3)
    assert bool((output.box_size > 0).all())
    assert output.feature.shape == (3, net_config.feature_dim)
    assert output.completion.shape == (3, net_config.completion_grid ** 2, 3)
    if gravity_aligned:  # a heading only: z stays z; R = the best quarter turn after the correction
        assert torch.allclose(output.rotation[:, 2], torch.tensor([0.0, 0, 1]).expand(3, 3), atol=1e-6)
        assert output.quadrant_logits.shape == (3, 4)
        turns = quarter_turns(output.quadrant_logits.argmax(dim=1))
        assert torch.allclose(output.rotation, turns @ output.residual_rotation, atol=1e-6)
    else:
        assert output.quadrant_logits is None and output.residual_rotation is None
    assert model(points, torch.zeros(3)).completion is None


def test_forward_checks_its_inputs(tiny_pose_configs):
    model = PoseNet(tiny_pose_configs[0])
    with pytest.raises(ValueError, match=r"points: expected \(B, N, 3\)"):
        model(torch.zeros(2, 128, 4), torch.zeros(2))
    with pytest.raises(ValueError, match="floor_height"):
        model(torch.zeros(2, 128, 3), torch.zeros(3))


def test_default_network_is_a_few_megabytes():
    count = parameter_count(PoseNet(PoseNetConfig()))
    assert 300_000 < count < 2_000_000


def test_quarter_turns_turn_clockwise_by_quadrant():
    turns = quarter_turns(torch.tensor([0, 1, 2]))
    assert torch.allclose(turns[1] @ torch.tensor([1.0, 0, 0]), torch.tensor([0.0, -1, 0]), atol=1e-6)
    assert torch.allclose(turns[2], torch.diag(torch.tensor([-1.0, -1, 1])), atol=1e-6)
