"""Camera geometry shared by training and the service: letterbox, the K transform, focal normalisation.

This module needs numpy only (OpenCV is imported lazily by `warp_image`), so the torch-free service uses the
very same functions as training.

Conventions
-----------
* Pinhole camera in OpenCV's frame: x right, y down, z forward. K is a 3x3 float matrix.
* Pixel coordinates are continuous with BOP's convention: pixel (i, j) covers [i, i+1) x [j, j+1), so its
  centre is at (i + 0.5, j + 0.5). Under this convention resizing an image by s is exactly `x' = s x`.
* Every geometric image transform is a 3x3 affine matrix `A` acting on homogeneous pixel coordinates.
  The image is warped with `warp_image(image, A, size)` and the intrinsics with `transform_intrinsics(K, A)`
  (= A @ K). Training augmentation, the network letterbox and the service all go through these two functions.
* Metric depth is only defined together with a focal length. The network regresses the *canonical* depth
  `t_z * f_canonical / f`, with `f = sqrt(fx * fy)` of the intrinsics of the network input, and decoding
  rescales by the same focal length (`metric_depth_from_canonical`). So one checkpoint serves any calibrated
  camera: a camera with 1.5x the focal length sees the same object 1.5x larger, and the canonical depth
  target shrinks by exactly 1/1.5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Padding colour of the letterbox (ImageNet mean in uint8 RGB): after normalisation it is ~0.
LETTERBOX_PAD_RGB: tuple[int, int, int] = (124, 116, 104)


def as_intrinsics(K: np.ndarray | list) -> np.ndarray:
    """Validate and return K as a float64 (3, 3) array."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"intrinsics must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError("intrinsics contain NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"focal lengths must be > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
    return K


def intrinsics_from_params(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """K from the four pinhole parameters (no skew)."""
    return as_intrinsics([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


# ----------------------------------------------------------------------------------------------------------
# Affine pixel transforms


def scale_translate(sx: float, sy: float, tx: float = 0.0, ty: float = 0.0) -> np.ndarray:
    """A = [[sx, 0, tx], [0, sy, ty], [0, 0, 1]]: scale about the origin, then shift (pixels)."""
    return np.array([[sx, 0.0, tx], [0.0, sy, ty], [0.0, 0.0, 1.0]], dtype=np.float64)


def letterbox_transform(
    src_hw: tuple[int, int], dst_hw: tuple[int, int]
) -> tuple[np.ndarray, tuple[int, int]]:
    """The affine that fits an image of size src_hw into dst_hw keeping its aspect ratio, centred.

    Returns (A, (content_h, content_w)). The resized content size is rounded to whole pixels and the two
    axes get their own exact scale (content / source), so A maps the image's corners exactly onto the
    content's corners.
    """
    src_h, src_w = int(src_hw[0]), int(src_hw[1])
    dst_h, dst_w = int(dst_hw[0]), int(dst_hw[1])
    if min(src_h, src_w, dst_h, dst_w) <= 0:
        raise ValueError(f"image sizes must be positive, got {src_hw} -> {dst_hw}")
    scale = min(dst_w / src_w, dst_h / src_h)
    new_w = min(dst_w, max(1, round(src_w * scale)))
    new_h = min(dst_h, max(1, round(src_h * scale)))
    pad_x = (dst_w - new_w) // 2
    pad_y = (dst_h - new_h) // 2
    return scale_translate(new_w / src_w, new_h / src_h, pad_x, pad_y), (new_h, new_w)


def transform_intrinsics(K: np.ndarray, A: np.ndarray) -> np.ndarray:
    """The intrinsics of the warped image: pixels move by A, so K' = A @ K."""
    return np.asarray(A, dtype=np.float64) @ np.asarray(K, dtype=np.float64)


def transform_points(points_xy: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Apply A to (..., 2) pixel coordinates."""
    points_xy = np.asarray(points_xy, dtype=np.float64)
    return points_xy @ A[:2, :2].T + A[:2, 2]


def transform_boxes_xyxy(boxes: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Apply an axis-aligned A (scale and shift, no rotation) to (..., 4) xyxy boxes."""
    boxes = np.asarray(boxes, dtype=np.float64)
    corners = transform_points(boxes.reshape(*boxes.shape[:-1], 2, 2), A)
    return corners.reshape(boxes.shape)


def invert_affine(A: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 affine pixel transform."""
    return np.linalg.inv(np.asarray(A, dtype=np.float64))


def opencv_warp_matrix(A: np.ndarray) -> np.ndarray:
    """The 2x3 matrix for cv2.warpAffine, whose pixel centres sit at integers (ours at +0.5)."""
    shift = scale_translate(1.0, 1.0, 0.5, 0.5)
    unshift = scale_translate(1.0, 1.0, -0.5, -0.5)
    return (unshift @ np.asarray(A, dtype=np.float64) @ shift)[:2]


def warp_image(
    image: np.ndarray,
    A: np.ndarray,
    dst_hw: tuple[int, int],
    pad_value: tuple[int, ...] | int = LETTERBOX_PAD_RGB,
    interpolation: str = "linear",
) -> np.ndarray:
    """Warp an image (H, W[, C]) by A into an image of size dst_hw.

    Masks should use interpolation="nearest". Pass the same A to `transform_intrinsics`.
    """
    import cv2  # lazily: only this function needs OpenCV

    flags = {"linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST, "area": cv2.INTER_AREA}[interpolation]
    if image.ndim == 2 and not isinstance(pad_value, int):
        pad_value = int(pad_value[0])
    border = pad_value if isinstance(pad_value, int) else tuple(int(v) for v in pad_value)
    return cv2.warpAffine(
        image,
        opencv_warp_matrix(A),
        (int(dst_hw[1]), int(dst_hw[0])),
        flags=flags,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border,
    )


@dataclass(frozen=True)
class Letterboxed:
    """A frame prepared for the network, with what is needed to map results back."""

    image: np.ndarray  # (H_in, W_in, 3) uint8 RGB
    intrinsics: np.ndarray  # K of the network input (3, 3)
    transform: np.ndarray  # A: original pixels -> network-input pixels

    def boxes_to_original(self, boxes_xyxy: np.ndarray) -> np.ndarray:
        """Map xyxy boxes in network-input pixels back to the original image."""
        return transform_boxes_xyxy(boxes_xyxy, invert_affine(self.transform))


def letterbox(image: np.ndarray, K: np.ndarray, dst_hw: tuple[int, int]) -> Letterboxed:
    """Fit an RGB frame and its intrinsics into the network input size (the one shared entry point)."""
    import cv2

    A, content_hw = letterbox_transform(image.shape[:2], dst_hw)
    if A[0, 0] < 1.0:
        # INTER_AREA is only implemented by resize; resize then paste keeps the same A exactly.
        content = cv2.resize(image, content_hw[::-1], interpolation=cv2.INTER_AREA)
        warped = _paste_into_canvas(content.reshape(*content_hw, *image.shape[2:]), A, dst_hw)
    elif A[0, 0] == 1.0 and A[1, 1] == 1.0:
        # A frame that fits at scale 1 (640x480 into 640x640) only moves by whole pixels: a copy gives the
        # warp's pixels without resampling.
        warped = _paste_into_canvas(image, A, dst_hw)
    else:
        warped = warp_image(image, A, dst_hw, interpolation="linear")
    return Letterboxed(image=warped, intrinsics=transform_intrinsics(as_intrinsics(K), A), transform=A)


def _paste_into_canvas(content: np.ndarray, A: np.ndarray, dst_hw: tuple[int, int]) -> np.ndarray:
    """`content` (already at A's scale) at A's whole-pixel offset in a canvas of the padding colour."""
    import cv2

    new_h, new_w = content.shape[:2]
    pad_x, pad_y = int(A[0, 2]), int(A[1, 2])
    bottom, right = int(dst_hw[0]) - new_h - pad_y, int(dst_hw[1]) - new_w - pad_x
    if content.ndim == 3 and content.shape[2] == 3 and min(pad_x, pad_y, bottom, right) >= 0:
        # One pass of OpenCV's border copy: filling a (H, W, 3) canvas by numpy broadcast and then copying
        # into it costs four times as long (5.8 against 1.4 ms for 640x480 into 640x640).
        return cv2.copyMakeBorder(content, pad_y, bottom, pad_x, right, cv2.BORDER_CONSTANT,
                                  value=LETTERBOX_PAD_RGB)  # fmt: skip
    out = np.empty((int(dst_hw[0]), int(dst_hw[1]), *content.shape[2:]), dtype=content.dtype)
    out[...] = np.asarray(
        LETTERBOX_PAD_RGB[: content.shape[2]] if content.ndim == 3 else LETTERBOX_PAD_RGB[0]
    )
    out[pad_y : pad_y + new_h, pad_x : pad_x + new_w] = content
    return out


# ----------------------------------------------------------------------------------------------------------
# Projection and the pose parametrisation of the network


def focal_length(K: np.ndarray) -> float:
    """The focal length used for depth normalisation: the geometric mean of fx and fy (pixels)."""
    return float(np.sqrt(K[0, 0] * K[1, 1]))


def canonical_depth_from_metric(t_z: np.ndarray | float, K: np.ndarray, canonical_focal: float) -> np.ndarray:
    """Depth as a camera of focal `canonical_focal` would need it for the same image size of the object."""
    return np.asarray(t_z, dtype=np.float64) * canonical_focal / focal_length(K)


def metric_depth_from_canonical(
    z_canon: np.ndarray | float, K: np.ndarray, canonical_focal: float
) -> np.ndarray:
    """Inverse of `canonical_depth_from_metric`."""
    return np.asarray(z_canon, dtype=np.float64) * focal_length(K) / canonical_focal


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Project (..., 3) camera-frame points to (..., 2) pixels."""
    points_cam = np.asarray(points_cam, dtype=np.float64)
    uvw = points_cam @ np.asarray(K, dtype=np.float64).T
    return uvw[..., :2] / uvw[..., 2:3]


def box_corners(min_xyz: np.ndarray | tuple, size_xyz: np.ndarray | tuple) -> np.ndarray:
    """The 8 corners (8, 3) of an axis-aligned box given its min corner and edge lengths (same unit).

    Corner i takes the max x if i & 4, the max y if i & 2 and the max z if i & 1.
    """
    lo = np.asarray(min_xyz, dtype=np.float64)
    size = np.asarray(size_xyz, dtype=np.float64)
    takes_max = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=bool)
    return np.where(takes_max, lo + size, lo)


def backproject(uv: np.ndarray, depth: np.ndarray | float, K: np.ndarray) -> np.ndarray:
    """t = depth * K^-1 (u, v, 1): the camera-frame point at pixel uv and camera-z `depth`."""
    uv = np.asarray(uv, dtype=np.float64)
    ones = np.ones((*uv.shape[:-1], 1))
    rays = np.concatenate([uv, ones], axis=-1) @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T
    return rays * np.asarray(depth, dtype=np.float64)[..., None]


def rotation_to_ray(direction: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the optical axis (0, 0, 1) onto `direction` (..., 3).

    R = I + [v]x + [v]x^2 / (1 + c) with v = z x d, c = z . d; smooth everywhere in front of the camera.
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    vx, vy = -d[..., 1], d[..., 0]
    c = d[..., 2]
    zero = np.zeros_like(c)
    skew = np.stack(
        [np.stack([zero, zero, vy], -1), np.stack([zero, zero, -vx], -1), np.stack([-vy, vx, zero], -1)], -2
    )
    eye = np.broadcast_to(np.eye(3), skew.shape)
    return eye + skew + skew @ skew / (1.0 + c)[..., None, None]


def egocentric_to_allocentric(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rotation relative to the viewing ray through the object's centre: R_allo = R_ray^T R."""
    return np.swapaxes(rotation_to_ray(t), -1, -2) @ R


def allocentric_to_egocentric(R_allo: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Inverse of `egocentric_to_allocentric`."""
    return rotation_to_ray(t) @ R_allo


@dataclass(frozen=True)
class PoseTargets:
    """What the pose heads regress for one instance, in network-input terms."""

    center: np.ndarray  # (2,) projected object origin, normalised to [0, 1] of the input (x / W, y / H)
    log_canonical_depth: float  # log of the canonical depth in metres
    rotation: np.ndarray  # (3, 3) the rotation the rotation head regresses (allocentric or egocentric)


def encode_pose(
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    input_hw: tuple[int, int],
    canonical_focal: float,
    allocentric: bool = True,
) -> PoseTargets:
    """Turn a metric pose (R model->camera, t in metres) into the network's targets for input K."""
    t = np.asarray(t, dtype=np.float64)
    if t[2] <= 0:
        raise ValueError(f"object must be in front of the camera, got t_z={t[2]}")
    uv = project(t, K)
    center = uv / np.array([input_hw[1], input_hw[0]], dtype=np.float64)
    log_depth = float(np.log(canonical_depth_from_metric(t[2], K, canonical_focal)))
    rotation = egocentric_to_allocentric(R, t) if allocentric else np.asarray(R, dtype=np.float64)
    return PoseTargets(center=center, log_canonical_depth=log_depth, rotation=rotation)


def decode_pose(
    targets: PoseTargets,
    K: np.ndarray,
    input_hw: tuple[int, int],
    canonical_focal: float,
    allocentric: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `encode_pose`: (R, t) with t = t_z K^-1 (u, v, 1) in metres. Mirrors model/geometry.py."""
    uv = np.asarray(targets.center, dtype=np.float64) * np.array([input_hw[1], input_hw[0]], dtype=np.float64)
    t_z = metric_depth_from_canonical(np.exp(targets.log_canonical_depth), K, canonical_focal)
    t = backproject(uv, t_z, K)
    R = allocentric_to_egocentric(targets.rotation, t) if allocentric else np.asarray(targets.rotation)
    return R, t
