"""Image sources for backgrounds and surfaces: the user's photos and cheap procedural backdrops."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from training.synthesis.config import BackgroundConfig

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def background_files(cfg: BackgroundConfig) -> list[Path]:
    """The photos of `--backgrounds` (recursively), or none."""
    if not cfg.image_dir:
        return []
    from model.errors import DatasetError

    folder = Path(cfg.image_dir)
    if not folder.is_dir():
        raise DatasetError(folder, "background folder does not exist", field="--backgrounds")
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise DatasetError(folder, "no jpg/png images in the background folder", field="--backgrounds")
    return files


def photo_crop(rng: np.random.Generator, files: list[Path], w: int, h: int) -> np.ndarray:
    """A random crop (half to all of the photo) of a random photo, resized to (h, w), RGB."""
    import cv2

    from model.errors import DatasetError

    path = files[int(rng.integers(len(files)))]
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(path, "cannot decode background image")
    ih, iw = image.shape[:2]
    scale = rng.uniform(0.5, 1.0)
    cw = max(8, min(iw, int(round(scale * min(iw, ih * w / h)))))
    ch = max(8, min(ih, int(round(cw * h / w))))
    x0 = int(rng.integers(0, iw - cw + 1))
    y0 = int(rng.integers(0, ih - ch + 1))
    crop = cv2.resize(image[y0 : y0 + ch, x0 : x0 + cw], (w, h), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(crop[:, :, ::-1])


def procedural_background(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """A cheap random backdrop: smooth colour fields, random shapes or stripes, drawn at low resolution."""
    import cv2

    sw, sh = max(8, w // 4), max(8, h // 4)
    kind = int(rng.integers(3))
    if kind == 0:  # smooth colour field
        grid = rng.integers(0, 256, size=(int(rng.integers(2, 7)), int(rng.integers(2, 7)), 3)).astype(
            np.uint8
        )
        small = cv2.resize(grid, (sw, sh), interpolation=cv2.INTER_CUBIC)
    elif kind == 1:  # clutter of shapes
        small = np.empty((sh, sw, 3), dtype=np.uint8)
        small[:] = rng.integers(0, 256, size=3)
        for _ in range(int(rng.integers(5, 25))):
            colour = tuple(int(c) for c in rng.integers(0, 256, size=3))
            x, y = int(rng.integers(0, sw)), int(rng.integers(0, sh))
            size = int(rng.integers(2, max(3, sw // 3)))
            shape = int(rng.integers(3))
            if shape == 0:
                cv2.rectangle(small, (x, y), (x + size, y + int(rng.integers(2, size + 2))), colour, -1)
            elif shape == 1:
                cv2.circle(small, (x, y), size // 2 + 1, colour, -1)
            else:
                x2, y2 = int(rng.integers(0, sw)), int(rng.integers(0, sh))
                cv2.line(small, (x, y), (x2, y2), colour, int(rng.integers(1, 4)))
    else:  # stripes / checker
        period = rng.uniform(3, 20)
        angle = rng.uniform(0, math.pi)
        yy, xx = np.mgrid[0:sh, 0:sw].astype(np.float32)
        phase = (xx * math.cos(angle) + yy * math.sin(angle)) / period
        pattern = (np.floor(phase) % 2).astype(bool)
        if rng.random() < 0.5:
            pattern ^= (np.floor((-xx * math.sin(angle) + yy * math.cos(angle)) / period) % 2).astype(bool)
        a, b = rng.integers(0, 256, size=(2, 3)).astype(np.uint8)
        small = np.where(pattern[:, :, None], a, b).astype(np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
