"""Pose-consistent augmentation: photometric changes, and geometric ones that keep the pinhole model exact.

Geometric augmentation here is only what a camera could have produced: a random scale (zoom), crop and shift
of the image. Each is a 3x3 affine A on pixel coordinates; the image goes through `model.camera.warp_image`
and the intrinsics through `model.camera.transform_intrinsics` (K' = A K), while the pose (R, t) is left
untouched, so the model points projected with K' [R | t] land exactly on the warped object.

There is deliberately no horizontal flip: a mirrored image is the view of a mirrored (opposite-chirality)
object, which no rotation R of the real object reproduces, so it would teach wrong rotations. Rotating the
image in-plane is not offered either: it is exact only with a matching change of R, and it gains little
once the rotation is regressed allocentrically.

The random geometric A is composed with the network letterbox (`model.camera.letterbox_transform`) and the
image is warped once, so every training image is resampled a single time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model import camera


@dataclass(frozen=True)
class PhotometricConfig:
    """Probabilities and ranges of the colour and quality changes (applied to uint8 RGB)."""

    p_color: float = 0.8
    brightness: float = 0.3  # multiplicative factor drawn in [1 - b, 1 + b]
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.03  # shift as a fraction of the full hue circle
    p_blur: float = 0.2
    blur_sigma: tuple[float, float] = (0.3, 1.5)  # pixels
    p_noise: float = 0.3
    noise_std: tuple[float, float] = (2.0, 8.0)  # uint8 levels
    p_jpeg: float = 0.3
    jpeg_quality: tuple[int, int] = (30, 90)


@dataclass(frozen=True)
class GeometricConfig:
    """Random zoom and shift about the image centre (relative to the letterboxed frame)."""

    p: float = 0.8
    scale: tuple[float, float] = (0.75, 1.33)  # zoom factor; > 1 crops, < 1 shrinks inside padding
    max_shift: float = 0.15  # fraction of the image width/height


@dataclass(frozen=True)
class AugmentConfig:
    """Everything the training augmentation does; `enabled=False` gives the plain letterbox."""

    enabled: bool = True
    photometric: PhotometricConfig = field(default_factory=PhotometricConfig)
    geometric: GeometricConfig = field(default_factory=GeometricConfig)


@dataclass(frozen=True)
class AugmentedView:
    """The network-input image, its intrinsics, and the pixel transform from the source image."""

    image: np.ndarray  # (H, W, 3) uint8 RGB
    K: np.ndarray  # (3, 3) network-input intrinsics, = transform @ K_source
    transform: np.ndarray  # (3, 3) A: source pixels -> network-input pixels


# ----------------------------------------------------------------------------------------------------------
# Geometric


def sample_geometric(
    rng: np.random.Generator, src_hw: tuple[int, int], config: GeometricConfig
) -> np.ndarray:
    """A random zoom about the image centre followed by a shift; identity with probability 1 - p."""
    if rng.random() >= config.p:
        return np.eye(3)
    height, width = src_hw
    lo, hi = config.scale
    scale = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))  # log-uniform: zoom in and out alike
    shift_x = rng.uniform(-config.max_shift, config.max_shift) * width
    shift_y = rng.uniform(-config.max_shift, config.max_shift) * height
    centre_x, centre_y = width / 2.0, height / 2.0
    to_centre = camera.scale_translate(1.0, 1.0, -centre_x, -centre_y)
    back = camera.scale_translate(scale, scale, centre_x + shift_x, centre_y + shift_y)
    return back @ to_centre


def network_transform(geometric: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """Compose a source-space geometric A with the letterbox into the network input: L @ A."""
    letterbox, _ = camera.letterbox_transform(src_hw, dst_hw)
    return letterbox @ geometric


def warp_mask(mask: np.ndarray, transform: np.ndarray, dst_hw: tuple[int, int]) -> np.ndarray:
    """Warp a mask with nearest-neighbour sampling and zero padding (the same A as its image)."""
    warped = camera.warp_image(mask.astype(np.uint8), transform, dst_hw, pad_value=0, interpolation="nearest")
    return warped > 0


# ----------------------------------------------------------------------------------------------------------
# Photometric


def apply_photometric(image: np.ndarray, rng: np.random.Generator, config: PhotometricConfig) -> np.ndarray:
    """Colour jitter, blur, sensor noise and JPEG artefacts, each with its own probability."""
    import cv2

    out = image
    if rng.random() < config.p_color:
        out = _color_jitter(out, rng, config)
    if rng.random() < config.p_blur:
        sigma = rng.uniform(*config.blur_sigma)
        out = cv2.GaussianBlur(out, (0, 0), sigmaX=sigma)
    if rng.random() < config.p_noise:
        std = rng.uniform(*config.noise_std)
        noisy = out.astype(np.float32) + rng.normal(0.0, std, out.shape).astype(np.float32)
        out = np.clip(noisy, 0, 255).astype(np.uint8)
    if rng.random() < config.p_jpeg:
        quality = int(rng.integers(config.jpeg_quality[0], config.jpeg_quality[1] + 1))
        ok, buffer = cv2.imencode(".jpg", out[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok:
            out = cv2.imdecode(buffer, cv2.IMREAD_COLOR)[:, :, ::-1]
    return np.ascontiguousarray(out)


def _color_jitter(image: np.ndarray, rng: np.random.Generator, config: PhotometricConfig) -> np.ndarray:
    """Brightness, contrast, saturation and hue in random order, each a uint8 -> uint8 table or blend."""
    import cv2

    out = np.ascontiguousarray(image)
    levels = np.arange(256, dtype=np.float32)
    for step in rng.permutation(4):
        if step == 0 and config.brightness > 0:
            factor = rng.uniform(1 - config.brightness, 1 + config.brightness)
            out = cv2.LUT(out, np.clip(levels * factor, 0, 255).astype(np.uint8))
        elif step == 1 and config.contrast > 0:
            factor = rng.uniform(1 - config.contrast, 1 + config.contrast)
            mean = float(cv2.cvtColor(out, cv2.COLOR_RGB2GRAY).mean())
            out = cv2.LUT(out, np.clip((levels - mean) * factor + mean, 0, 255).astype(np.uint8))
        elif step == 2 and config.saturation > 0:
            factor = rng.uniform(1 - config.saturation, 1 + config.saturation)
            grey = cv2.cvtColor(cv2.cvtColor(out, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
            out = cv2.addWeighted(out, factor, grey, 1.0 - factor, 0.0)
        elif step == 3 and config.hue > 0:
            hsv = cv2.cvtColor(out, cv2.COLOR_RGB2HSV)
            shift = int(round(rng.uniform(-config.hue, config.hue) * 180))  # OpenCV hue is 0..179
            hue_table = ((np.arange(256) + shift) % 180).astype(np.uint8)
            hsv[..., 0] = cv2.LUT(hsv[..., 0], hue_table)
            out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return out


# ----------------------------------------------------------------------------------------------------------
# The one entry point used by the dataset


def prepare_view(
    image: np.ndarray,
    K: np.ndarray,
    dst_hw: tuple[int, int],
    config: AugmentConfig | None,
    rng: np.random.Generator,
) -> AugmentedView:
    """Augment (if configured) and letterbox an RGB image and its K to the network input, one resampling.

    Without augmentation this is exactly `model.camera.letterbox`, the same path the service uses.
    """
    K = camera.as_intrinsics(K)
    src_hw = image.shape[:2]
    if config is None or not config.enabled:
        boxed = camera.letterbox(image, K, dst_hw)
        return AugmentedView(image=boxed.image, K=boxed.intrinsics, transform=boxed.transform)
    image = apply_photometric(image, rng, config.photometric)
    transform = network_transform(sample_geometric(rng, src_hw, config.geometric), src_hw, dst_hw)
    warped = camera.warp_image(image, transform, dst_hw, interpolation="linear")
    return AugmentedView(image=warped, K=camera.transform_intrinsics(K, transform), transform=transform)
