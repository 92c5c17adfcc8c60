"""Pose geometry in torch: the 6D rotation, the allocentric correction and the decoding of the pose heads.

These are the torch twins of the numpy functions in `model/camera.py` (which owns the conventions and their
documentation); they run inside the network and the exported ONNX graph. Tests check that the two agree.

Rotation representation (Zhou et al., "On the Continuity of Rotation Representations", CVPR 2019): the six
numbers are the first two *columns* of R, (r11, r21, r31, r12, r22, r32). Gram-Schmidt turns them into an
orthonormal basis b1, b2 and b3 = b1 x b2 gives R = [b1 | b2 | b3].
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """(..., 6) first two columns -> (..., 3, 3) rotation matrix by Gram-Schmidt."""
    a1, a2 = rot6d[..., 0:3], rot6d[..., 3:6]
    b1 = F.normalize(a1, dim=-1, eps=1e-6)
    b2 = F.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-6)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns, concatenated column by column."""
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rotation_to_ray(direction: torch.Tensor) -> torch.Tensor:
    """Smallest rotation taking (0, 0, 1) onto `direction` (..., 3); see model.camera.rotation_to_ray."""
    d = F.normalize(direction, dim=-1, eps=1e-9)
    vx, vy, c = -d[..., 1], d[..., 0], d[..., 2]
    zero = torch.zeros_like(c)
    skew = torch.stack(
        [
            torch.stack([zero, zero, vy], -1),
            torch.stack([zero, zero, -vx], -1),
            torch.stack([-vy, vx, zero], -1),
        ],
        -2,
    )
    eye = torch.eye(3, dtype=d.dtype, device=d.device).expand_as(skew)
    return eye + skew + skew @ skew / (1.0 + c).clamp_min(1e-6)[..., None, None]


def focal_length(K: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (...): sqrt(fx * fy), the focal length of depth normalisation."""
    return torch.sqrt(K[..., 0, 0] * K[..., 1, 1])


MIN_BOX_PIXELS = 0.5  # a box narrower than half a pixel is clamped, so that log b stays finite


def log_depth_from_box(
    log_size: torch.Tensor, boxes: torch.Tensor, input_hw: tuple[int, int], canonical_focal: float
) -> torch.Tensor:
    """Box-relative depth: log canonical depth = log S + log canonical_focal - log b.

    An object S metres across whose box spans b pixels lies at t_z = f S / b (pinhole), so its canonical
    depth t_z * canonical_focal / f is canonical_focal * S / b, whatever the camera. b is the geometric mean
    of the box's width and height in input pixels; boxes are (..., 4) cxcywh normalised to the input, and
    log_size is (...) log metres.
    """
    width = (boxes[..., 2] * float(input_hw[1])).clamp_min(MIN_BOX_PIXELS)
    height = (boxes[..., 3] * float(input_hw[0])).clamp_min(MIN_BOX_PIXELS)
    return log_size + math.log(canonical_focal) - 0.5 * (torch.log(width) + torch.log(height))


def backproject(uv: torch.Tensor, depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """t = depth * K^-1 (u, v, 1) for (B, Q, 2) pixels, (B, Q) depth and (B, 3, 3) K, without inverting K.

    Solving the upper-triangular pinhole model directly keeps the ONNX graph free of matrix inverses.
    """
    fx, fy = K[:, 0, 0, None], K[:, 1, 1, None]
    cx, cy, skew = K[:, 0, 2, None], K[:, 1, 2, None], K[:, 0, 1, None]
    y = (uv[..., 1] - cy) / fy
    x = (uv[..., 0] - cx - skew * y) / fx
    return torch.stack([x * depth, y * depth, depth], dim=-1)


def decode_pose(
    rot6d: torch.Tensor,
    center: torch.Tensor,
    log_canonical_depth: torch.Tensor,
    K: torch.Tensor,
    input_hw: tuple[int, int],
    canonical_focal: float,
    allocentric: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose-head outputs -> (R (B, Q, 3, 3), t (B, Q, 3) metres) in the camera frame of the network input.

    center is normalised to [0, 1] of the input (B, Q, 2); log_canonical_depth is (B, Q); K is (B, 3, 3) in
    network-input pixels.
    """
    scale = torch.tensor([float(input_hw[1]), float(input_hw[0])], dtype=center.dtype, device=center.device)
    uv = center * scale
    depth = torch.exp(log_canonical_depth) * focal_length(K)[:, None] / canonical_focal
    t = backproject(uv, depth, K)
    R = rot6d_to_matrix(rot6d)
    if allocentric:
        R = rotation_to_ray(t) @ R
    return R, t
