"""What the camera does to the rendered light: white balance, exposure and gamma, defocus and motion blur,
noise. Drawn per image from `PostConfig`, applied to the composited sRGB frame before it is JPEG-encoded
(the JPEG quality is drawn here too)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from training.synthesis.config import PostConfig


@dataclass(frozen=True)
class SensorEffects:
    """One image's draw: per-channel gains (white balance times exposure), a gamma, blurs, noise, JPEG."""

    gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gamma: float = 1.0
    defocus_sigma: float = 0.0  # px, Gaussian
    motion_length: float = 0.0  # px, a line kernel
    motion_angle: float = 0.0  # radians
    noise_std: float = 0.0  # uint8 levels, plus shot noise that grows with the signal
    jpeg_quality: int = 95

    @classmethod
    def draw(cls, rng: np.random.Generator, post: PostConfig) -> SensorEffects:
        exposure = math.exp(rng.uniform(-1.0, 1.0) * math.log(1.0 + post.exposure_jitter))
        balance = 1.0 + rng.uniform(-post.white_balance_jitter, post.white_balance_jitter, size=3)
        balance /= balance.mean()
        defocus = (
            float(rng.uniform(0.4, post.max_defocus_sigma)) if rng.random() < post.blur_probability else 0.0
        )
        moving = rng.random() < post.motion_blur_probability
        lo, hi = post.jpeg_quality_range
        return cls(
            gains=tuple(float(g) for g in exposure * balance),
            gamma=float(math.exp(rng.uniform(-1.0, 1.0) * math.log(1.0 + post.gamma_jitter))),
            defocus_sigma=defocus,
            motion_length=float(rng.uniform(2.0, post.max_motion_px)) if moving else 0.0,
            motion_angle=float(rng.uniform(0.0, math.pi)),
            noise_std=float(rng.uniform(*post.noise_std_range)),
            jpeg_quality=int(rng.integers(lo, hi + 1)),
        )

    def at_scale(self, scale: float) -> SensorEffects:
        """The same optics seen with pixels `scale` times smaller (another sensor mode of the same view):
        blur lengths are in pixels, so they scale; noise and the tone curve are per pixel and stay."""
        if scale == 1.0:
            return self
        return replace(
            self, defocus_sigma=self.defocus_sigma * scale, motion_length=self.motion_length * scale
        )

    def apply(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The sensor's image of `rgb` (H, W, 3) uint8; returns a new uint8 array."""
        import cv2

        levels = np.arange(256, dtype=np.float32) / 255.0
        luts = np.empty((1, 256, 3), np.uint8)
        for c in range(3):  # one lookup table per channel: gain in linear light, then the tone curve
            lut = np.clip((levels**2.2 * self.gains[c]) ** (1.0 / (2.2 * self.gamma)), 0.0, 1.0)
            luts[0, :, c] = np.round(lut * 255.0).astype(np.uint8)
        out = cv2.LUT(np.ascontiguousarray(rgb), luts)
        if self.defocus_sigma > 0:
            out = cv2.GaussianBlur(out, (0, 0), self.defocus_sigma)
        if self.motion_length >= 1.5:
            out = cv2.filter2D(out, -1, motion_kernel(self.motion_length, self.motion_angle))
        if self.noise_std > 0.05:
            # Read noise plus shot noise: std = noise_std * sqrt(0.25 + level / 255), looked up per level.
            # The float32 steps are those of the plain formula, so the result is the same to the bit.
            std = self.noise_std * np.sqrt(0.25 + np.arange(256, dtype=np.float32) / 255.0)
            noisy = rng.standard_normal(out.shape, dtype=np.float32)
            noisy *= cv2.LUT(out, std.astype(np.float32))
            noisy += out
            noisy += 0.5
            out = np.clip(noisy, 0, 255, out=noisy).astype(np.uint8)
        return np.ascontiguousarray(out)


def motion_kernel(length: float, angle: float) -> np.ndarray:
    """A normalised line of `length` pixels at `angle`, anti-aliased by drawing it at 4x and shrinking."""
    import cv2

    size = int(math.ceil(length)) | 1
    big = np.zeros((4 * size, 4 * size), np.float32)
    c = 2.0 * size
    dx, dy = 2.0 * length * math.cos(angle), 2.0 * length * math.sin(angle)
    cv2.line(big, (int(c - dx), int(c - dy)), (int(c + dx), int(c + dy)), 1.0, 4)
    kernel = cv2.resize(big, (size, size), interpolation=cv2.INTER_AREA)
    return kernel / max(float(kernel.sum()), 1e-6)
