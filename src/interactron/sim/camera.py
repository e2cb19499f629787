"""The embedded simulator's pinhole camera as geometry: where a box seen from one pose appears
from another, if the object stood at a given depth.

The camera sits ``sim.camera_height`` above the floor, pitched by ``sim.camera_pitch_deg``,
with a square image of field of view ``sim.fov_deg`` (as ``sim/bullet/simulator.py`` renders
it). Benchmarks use it to map detections between the views of a task's tree.
"""

from __future__ import annotations

import math

import numpy as np

from interactron.config import SimConfig


def camera_basis(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """(3, 3) rows right, up and forward of the camera in world coordinates."""
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    fwd = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch),
                    math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    return np.stack([right, np.cross(right, fwd), fwd])


def project_boxes(boxes: np.ndarray, pose0: np.ndarray, pose1: np.ndarray, sim: SimConfig,
                  size: int, depths: np.ndarray) -> np.ndarray:
    """(N, Z, 4) xyxy pixel boxes, seen from ``pose1`` (x, y, yaw°), of the (N, 4) boxes seen
    from ``pose0``, each taken as an upright rectangle at each camera depth of ``depths``
    (NaN where part of it falls behind the camera)."""
    f, c = (size / 2) / math.tan(math.radians(sim.fov_deg) / 2), size / 2
    r0, r1 = (camera_basis(p[2], sim.camera_pitch_deg) for p in (pose0, pose1))
    eye0, eye1 = (np.array([p[0], p[1], sim.camera_height]) for p in (pose0, pose1))
    u, v = boxes[:, [0, 2, 0, 2]], boxes[:, [1, 1, 3, 3]]  # (N, 4) corners
    rays = np.stack([(u - c) / f, -(v - c) / f, np.ones_like(u)], -1)  # camera 0, unit depth
    world = eye0 + (rays[:, None] * depths[None, :, None, None]) @ r0  # (N, Z, 4, 3)
    cam = (world - eye1) @ r1.T
    z = np.maximum(cam[..., 2], 1e-3)
    pu, pv = c + f * cam[..., 0] / z, c - f * cam[..., 1] / z
    out = np.stack([pu.min(-1), pv.min(-1), pu.max(-1), pv.max(-1)], -1)
    return np.where((cam[..., 2] > 0.05).all(-1)[..., None], out, np.nan)


def floor_depth(boxes: np.ndarray, sim: SimConfig, size: int) -> np.ndarray:
    """(N,) camera depth at which the ray through each box's bottom centre meets the floor
    (inf where it points above the horizon): an object standing on the floor or on furniture
    is at most about this far."""
    f, c = (size / 2) / math.tan(math.radians(sim.fov_deg) / 2), size / 2
    r0 = camera_basis(0.0, sim.camera_pitch_deg)
    ray = np.stack([((boxes[:, 0] + boxes[:, 2]) / 2 - c) / f, -(boxes[:, 3] - c) / f,
                    np.ones(len(boxes))], -1) @ r0  # world direction, unit camera depth
    return np.where(ray[:, 2] < -1e-6, sim.camera_height / np.maximum(-ray[:, 2], 1e-6),
                    np.inf)
