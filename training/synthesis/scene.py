"""Random content of one synthetic image: camera, object poses, distractors and occluders, light, background.

Everything is drawn from a numpy Generator seeded per image ([seed, scene_id, im_id]), so an image does not
depend on which worker renders it or on what was rendered before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from training.synthesis.config import BackgroundConfig, SynthConfig
from training.synthesis.objects import ObjectModel

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


@dataclass
class Instance:
    key: int  # renderer mesh key: obj_id for objects, negative for distractors
    R: np.ndarray
    t: np.ndarray  # mm
    scale: float = 1.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    diffuse: float = 0.75
    specular: float = 0.15
    shininess: float = 24.0


@dataclass
class Frame:
    K: np.ndarray
    objects: list[Instance]  # annotated, in gt_id order
    distractors: list[Instance]
    light_dir: tuple[float, float, float]
    light_color: tuple[float, float, float]
    ambient: tuple[float, float, float]
    background: np.ndarray  # (H, W, 3) uint8 RGB
    noise_std: float = 0.0
    blur_sigma: float = 0.0
    extras: dict = field(default_factory=dict)

    @property
    def instances(self) -> list[Instance]:
        return self.objects + self.distractors


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform rotation from a normalised Gaussian quaternion."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def distractor_meshes() -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Unit-size shapes (about 1 mm across, scaled per instance): boxes, a sphere, cylinders, a torus."""
    import trimesh

    shapes = [
        trimesh.creation.box((1.0, 1.0, 1.0)),
        trimesh.creation.box((1.0, 0.4, 0.7)),
        trimesh.creation.box((1.0, 0.15, 0.5)),
        trimesh.creation.icosphere(subdivisions=2, radius=0.5),
        trimesh.creation.cylinder(radius=0.3, height=1.0, sections=24),
        trimesh.creation.cylinder(radius=0.5, height=0.2, sections=32),
        trimesh.creation.capsule(height=0.6, radius=0.2, count=(12, 12)),
        trimesh.creation.torus(major_radius=0.35, minor_radius=0.12, major_sections=24, minor_sections=12),
    ]
    return {-(i + 1): (np.asarray(m.vertices), np.asarray(m.faces)) for i, m in enumerate(shapes)}


class SceneSampler:
    """Draws frames for a fixed set of object models under a SynthConfig."""

    def __init__(self, config: SynthConfig, models: list[ObjectModel]) -> None:
        self.config = config
        self.models = models
        self.radius = {m.obj_id: 0.5 * m.diameter for m in models}
        self.distractor_keys = sorted(distractor_meshes_keys())
        self.backgrounds = _background_files(config.background)

    def sample(self, rng: np.random.Generator) -> Frame:
        cfg = self.config
        cam, sc, light = cfg.camera, cfg.scene, cfg.lighting
        w, h = cam.width, cam.height
        K = self._intrinsics(rng)
        n_max = sc.max_objects if sc.allow_repeats else min(sc.max_objects, len(self.models))
        n = int(rng.integers(min(sc.min_objects, n_max), n_max + 1))
        if sc.allow_repeats:
            chosen = [self.models[int(i)] for i in rng.integers(0, len(self.models), size=n)]
        else:
            chosen = [self.models[int(i)] for i in rng.permutation(len(self.models))[:n]]
        placed: list[tuple[np.ndarray, float]] = []
        objects = []
        for model in chosen:
            radius = self.radius[model.obj_id]
            t = self._free_position(rng, K, w, h, radius, placed, sc.tz_range_mm)
            placed.append((t, radius))
            objects.append(Instance(model.obj_id, random_rotation(rng), t, **self._material(rng)))
        distractors = []
        for _ in range(int(rng.integers(sc.min_distractors, sc.max_distractors + 1))):
            size = rng.uniform(*sc.distractor_size_mm)
            lo, hi = sc.tz_range_mm
            t = self._free_position(rng, K, w, h, 0.5 * size, placed, (0.8 * lo, 1.2 * hi), margin=-0.1)
            placed.append((t, 0.5 * size))
            distractors.append(self._distractor(rng, t, size))
        if objects and rng.random() < sc.occluder_probability:
            target = objects[int(rng.integers(len(objects)))]
            r = self.radius[target.key]
            frac = rng.uniform(0.55, 0.85)
            lateral = rng.uniform(-0.8, 0.8, size=2) * r
            t = target.t * frac + np.array([lateral[0], lateral[1], 0.0])
            distractors.append(self._distractor(rng, t, rng.uniform(0.4, 0.9) * 2 * r * frac))
        elevation = math.radians(rng.uniform(*light.light_elevation_deg))
        azimuth = rng.uniform(0, 2 * math.pi)
        # From the surface towards the light, camera frame (z forward): the light is on the camera side.
        light_dir = (
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            -math.sin(elevation),
        )
        colour = 1.0 + rng.uniform(-light.light_colour_jitter, light.light_colour_jitter, size=3)
        ambient = rng.uniform(*light.ambient_range) * (1.0 + 0.1 * rng.uniform(-1, 1, size=3))
        post = cfg.post
        return Frame(
            K=K,
            objects=objects,
            distractors=distractors,
            light_dir=light_dir,
            light_color=tuple(float(c) for c in colour),
            ambient=tuple(float(a) for a in ambient),
            background=self._background(rng, w, h),
            noise_std=float(rng.uniform(*post.noise_std_range)),
            blur_sigma=float(rng.uniform(0.4, 1.0)) if rng.random() < post.blur_probability else 0.0,
        )

    # --------------------------------------------------------------------------------------------------
    def _intrinsics(self, rng: np.random.Generator) -> np.ndarray:
        cam = self.config.camera
        f = 1.0 + rng.uniform(-cam.focal_jitter, cam.focal_jitter)
        aspect = 1.0 + rng.uniform(-cam.aspect_jitter, cam.aspect_jitter)
        dx, dy = rng.uniform(-cam.principal_jitter_px, cam.principal_jitter_px, size=2)
        return np.array(
            [[cam.fx * f, 0.0, cam.cx + dx], [0.0, cam.fy * f * aspect, cam.cy + dy], [0.0, 0.0, 1.0]]
        )

    def _free_position(
        self,
        rng: np.random.Generator,
        K: np.ndarray,
        w: int,
        h: int,
        radius: float,
        placed: list[tuple[np.ndarray, float]],
        tz_range: tuple[float, float],
        margin: float | None = None,
    ) -> np.ndarray:
        """A centre that projects inside the image and keeps a gap to earlier ones (best of 30 tries)."""
        m = self.config.scene.centre_margin if margin is None else margin
        gap = self.config.scene.min_centre_gap
        best, best_score = None, -np.inf
        for _ in range(30):
            z = rng.uniform(*tz_range)
            u = rng.uniform(m * w, (1 - m) * w)
            v = rng.uniform(m * h, (1 - m) * h)
            t = z * np.linalg.solve(K, np.array([u, v, 1.0]))
            score = min((np.linalg.norm(t - p) / (gap * (radius + r)) for p, r in placed), default=np.inf)
            if score >= 1.0:
                return t
            if score > best_score:
                best, best_score = t, score
        return best

    def _material(self, rng: np.random.Generator) -> dict:
        light = self.config.lighting
        return {
            "diffuse": float(rng.uniform(*light.diffuse_range)),
            "specular": float(rng.uniform(*light.specular_range)),
            "shininess": float(rng.uniform(*light.shininess_range)),
        }

    def _distractor(self, rng: np.random.Generator, t: np.ndarray, size: float) -> Instance:
        key = self.distractor_keys[int(rng.integers(len(self.distractor_keys)))]
        tint = tuple(float(c) for c in rng.uniform(0.1, 1.0, size=3))
        return Instance(key, random_rotation(rng), t, scale=float(size), tint=tint, **self._material(rng))

    def _background(self, rng: np.random.Generator, w: int, h: int) -> np.ndarray:
        cfg = self.config.background
        if self.backgrounds and rng.random() < cfg.image_probability:
            return _photo_background(rng, self.backgrounds, w, h)
        return procedural_background(rng, w, h)


def distractor_meshes_keys() -> list[int]:
    return [-(i + 1) for i in range(8)]


def _background_files(cfg: BackgroundConfig) -> list[Path]:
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


def _photo_background(rng: np.random.Generator, files: list[Path], w: int, h: int) -> np.ndarray:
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
