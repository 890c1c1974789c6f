"""Held-out figures of the pose network: OBB IoU and rotation error modulo symmetry (paper §6.2).

Used while training (the progress bar and the model card) and by the perception benchmark. The
IoU is the exact volume IoU of gravity-aligned boxes (``common.relations.gravity_box_iou``; the
network's boxes are, with the default ``gravity_aligned`` heading); the rotation error is the
RE of docs/metrics.md in degrees: the angle between the rotated x-axes (so the front counts),
minimised over the GT model's symmetries about z, the angle between z-axes for bodies of
revolution.
"""

from __future__ import annotations

import numpy as np
import torch

from common.catalog import SYMMETRIES
from common.geometry import matrix_to_quat
from common.obb import OBB
from common.relations import gravity_box_iou
from services.perception.pose.net import PoseNet
from services.perception.pose.training.data import PreparedPoses
from sim.metrics import rotation_error


def rotation_error_deg(rotation_pred: np.ndarray, rotation_gt: np.ndarray, symmetry: str) -> float:
    """RE in degrees between object rotations (3, 3), modulo the GT model's ``symmetry``."""
    return rotation_error(rotation_pred, rotation_gt, symmetry) * 100


def evaluate_model(model: PoseNet, samples: PreparedPoses, batch_size: int = 32) -> dict[str, float]:
    """Mean OBB IoU and rotation error (mean, median, deg) of ``model`` on prepared ``samples``.

    Works in each sample's normalised frame: IoU and angles do not change with the scale.
    """
    was_training = model.training
    model.eval()
    ious, errors = [], []
    for start in range(0, len(samples), batch_size):
        batch = samples.subset(np.arange(start, min(start + batch_size, len(samples))))
        with torch.inference_mode():
            output = model(torch.as_tensor(batch.points), torch.as_tensor(batch.floor_height))
        object_rotation = output.rotation.transpose(1, 2).double().numpy()
        center = (object_rotation @ output.box_center.double().numpy()[:, :, None])[:, :, 0]
        size = output.box_size.double().numpy()
        for i in range(len(batch)):
            predicted = OBB(center=center[i], rotation=matrix_to_quat(object_rotation[i]), extents=size[i])
            truth = OBB(center=batch.center[i].astype(np.float64), rotation=matrix_to_quat(batch.object_rotation[i].astype(np.float64)),
                        extents=batch.extents[i].astype(np.float64))
            ious.append(gravity_box_iou(predicted, truth))
            errors.append(rotation_error_deg(object_rotation[i], batch.object_rotation[i],
                                             SYMMETRIES[int(batch.symmetry[i])]))
    model.train(was_training)
    return {"mean_iou": float(np.mean(ious)), "rot_err_deg_mean": float(np.mean(errors)),
            "rot_err_deg_median": float(np.median(errors))}
