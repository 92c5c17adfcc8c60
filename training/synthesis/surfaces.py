"""Textures for what is not annotated: table tops, walls and distractor shapes.

Real scenes put objects on wood, cloth, paper and painted walls. The pool mixes three sources, drawn per
surface: crops of real photographs (`--backgrounds DIR`), crops of the texture maps of models that are not
annotated (printed packaging, scanned wood and plastic: real-photo texture that comes with the models), and
procedural patterns (wood grain, checker and tiles, colour fields, clutter).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from training.synthesis.backgrounds import photo_crop, procedural_background


class SurfacePool:
    """Draws (H, W, 3) uint8 sRGB surface textures from photos, texture-map crops and procedural patterns."""

    def __init__(self, photos: list[Path], texture_maps: list[np.ndarray], photo_weight: float = 0.4) -> None:
        self.photos = photos
        self.texture_maps = texture_maps
        self.photo_weight = photo_weight

    def draw(self, rng: np.random.Generator, size: int = 256) -> np.ndarray:
        roll = rng.random()
        if self.photos and roll < self.photo_weight:
            return photo_crop(rng, self.photos, size, size)
        if self.texture_maps and roll < self.photo_weight + 0.3:
            return texture_map_crop(rng, self.texture_maps[int(rng.integers(len(self.texture_maps)))], size)
        kind = rng.random()
        if kind < 0.35:
            return wood(rng, size)
        if kind < 0.55:
            return tiles(rng, size)
        return procedural_background(rng, size, size)


def texture_map_crop(rng: np.random.Generator, image: np.ndarray, size: int) -> np.ndarray:
    """A square crop (a quarter to a half of the map's side) of a model's texture map, resized to `size`."""
    import cv2

    h, w = image.shape[:2]
    side = int(rng.uniform(0.25, 0.5) * min(h, w))
    x0, y0 = int(rng.integers(0, w - side + 1)), int(rng.integers(0, h - side + 1))
    crop = image[y0 : y0 + side, x0 : x0 + side]
    return np.ascontiguousarray(cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA))


def wood(rng: np.random.Generator, size: int) -> np.ndarray:
    """Wood grain: stretched noise rings in a brown to blond palette, planks with dark seams."""
    import cv2

    base = np.array([rng.uniform(90, 200), rng.uniform(50, 140), rng.uniform(20, 80)])
    noise = rng.standard_normal((max(2, size // 32), max(2, size // 4))).astype(np.float32)
    noise = cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    yy = np.mgrid[0:size, 0:size][0].astype(np.float32)
    rings = np.sin((yy / size * rng.uniform(12, 40) + 2.5 * noise) * math.pi)
    shade = 1.0 + 0.18 * rings[:, :, None]
    image = base[None, None, :] * shade
    planks = int(rng.integers(1, 5))
    for k in range(1, planks):
        row = int(k * size / planks)
        image[max(0, row - 1) : row + 1] *= 0.55
    return np.clip(image, 0, 255).astype(np.uint8)


def tiles(rng: np.random.Generator, size: int) -> np.ndarray:
    """A checker or tile pattern in two random colours with grout lines."""
    cells = int(rng.integers(2, 9))
    a, b = rng.integers(0, 256, size=(2, 3))
    cell = size / cells
    index = np.arange(size)
    band = index // cell  # cell index along one axis
    near = index % cell < max(1.0, 0.04 * cell)  # grout along one axis
    if rng.random() < 0.6:
        checker = ((band[:, None] + band[None, :]) % 2).astype(bool)
    else:
        checker = np.zeros((size, size), bool)
    grout = near[:, None] | near[None, :]
    colours = np.stack([b, a]).astype(np.float32)  # index 0: b, 1: a; 2, 3: the same in grout
    palette = np.clip(np.concatenate([colours, colours * 0.6]), 0, 255).astype(np.uint8)
    return palette[checker.astype(np.intp) + 2 * grout]
