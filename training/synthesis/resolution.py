"""Per-scene sensor sizes: the image resolution of each scene and the pixel transform from the base camera.

A deployed robot meets cameras in their sensor modes (640x480, 848x480, 1280x720, 1920x1080: 4:3, 16:9,
16:10), not in a continuum of sizes, so `--resolutions` lists the modes to draw from; a scale range would
never change the aspect ratio, which is what changes the letterbox the network sees. Each mode is the
`--camera` lens seen through another sensor of the same family: the base image's field of view cropped,
centred, to the mode's aspect ratio (never extended beyond what the base camera sees) and scaled to the
mode's size. So a mode of the base's aspect ratio keeps the whole field of view, fx/fy stays as calibrated,
and the principal point keeps its offset from the image centre, scaled. K follows through model/camera.py's
one affine (`scale_translate`, `transform_intrinsics`), the one training and the service use.

The size is drawn per scene, not per image: BOP readers (training/bop.py among them) read one image size
per scene, and bop_toolkit's tools assume one per dataset. Its seed is [seed, scene_id, 0, 1]; numpy pads
an image's [seed, scene_id, im_id] with zeros to four words, so the two streams never meet.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from model.camera import intrinsics_from_params, scale_translate, transform_intrinsics
from model.errors import ConfigError

if TYPE_CHECKING:
    from training.synthesis.config import CameraConfig

# Each side at most this: the silhouette pass renders on a canvas three times the image size, which must fit
# GL's largest renderbuffer (16384 on llvmpipe).
MAX_SIDE = 4096


@dataclass(frozen=True, eq=False)
class SensorMode:
    """One scene's image size and the affine from base-camera pixels to its pixels."""

    width: int
    height: int
    transform: np.ndarray  # (3, 3) model.camera affine: K_scene = transform @ K_base

    @property
    def scale(self) -> float:
        """Size of a base pixel in this mode's pixels (what pixel-sized effects such as blur scale by)."""
        return float(self.transform[0, 0])


def sensor_transform(base_wh: tuple[int, int], size_wh: tuple[int, int]) -> np.ndarray:
    """The affine taking the base image (width, height) to a sensor of `size_wh`: scale by
    s = max(W / W0, H / H0) (the largest centred crop of the base view with the new aspect ratio), then
    shift so that the base image centre lands on the new image centre."""
    (w0, h0), (w, h) = base_wh, size_wh
    s = max(w / w0, h / h0)
    return scale_translate(s, s, 0.5 * (w - s * w0), 0.5 * (h - s * h0))


def base_mode(camera: CameraConfig) -> SensorMode:
    """The `--camera` size itself (the identity transform): every scene when `resolutions` is empty."""
    return SensorMode(camera.width, camera.height, scale_translate(1.0, 1.0))


def mode_of(camera: CameraConfig, size_wh: tuple[int, int]) -> SensorMode:
    """The sensor mode of one (width, height) of `camera.resolutions`."""
    w, h = int(size_wh[0]), int(size_wh[1])
    return SensorMode(w, h, sensor_transform((camera.width, camera.height), (w, h)))


def scene_mode(camera: CameraConfig, seed: int, scene_id: int) -> SensorMode:
    """The mode of scene `scene_id`: one of `camera.resolutions`, uniformly (repeat a size to weight it),
    from the scene's own stream; the base size when the list is empty."""
    if not camera.resolutions:
        return base_mode(camera)
    rng = np.random.default_rng([seed, scene_id, 0, 1])
    return mode_of(camera, camera.resolutions[int(rng.integers(len(camera.resolutions)))])


def check_resolutions(camera: CameraConfig) -> None:
    """Raise ConfigError for a size that is too small or large, or that would put the (unjittered) principal
    point outside its image."""
    base_K = intrinsics_from_params(camera.fx, camera.fy, camera.cx, camera.cy)
    for w, h in camera.resolutions:
        if not (8 <= w <= MAX_SIDE and 8 <= h <= MAX_SIDE):
            raise ConfigError(
                f"camera.resolutions (--resolutions): {w}x{h} must lie within 8..{MAX_SIDE} px per side"
            )
        K = transform_intrinsics(base_K, sensor_transform((camera.width, camera.height), (w, h)))
        if not (0 < K[0, 2] < w and 0 < K[1, 2] < h):
            raise ConfigError(
                f"camera.resolutions (--resolutions): at {w}x{h} the principal point of --camera lands at "
                f"({K[0, 2]:.1f}, {K[1, 2]:.1f}), outside the image"
            )


def parse_resolutions(text: str) -> tuple[tuple[int, int], ...]:
    """`640x480,848x480,1280x720` as given to --resolutions: (width, height) pairs."""
    sizes = []
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        pieces = part.lower().split("x")
        try:
            if len(pieces) != 2:
                raise ValueError(part)
            sizes.append((int(pieces[0]), int(pieces[1])))
        except ValueError:
            raise ConfigError(f"--resolutions wants WIDTHxHEIGHT,WIDTHxHEIGHT,...; got {text!r}") from None
    if not sizes:
        raise ConfigError(f"--resolutions: no size in {text!r}")
    return tuple(sizes)
