"""Random content of one synthetic image: camera, object poses, distractors and occluders, light, background.

Everything is drawn from a numpy Generator seeded per image ([seed, scene_id, im_id]), so an image does not
depend on which worker renders it or on what was rendered before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from model.camera import transform_intrinsics
from model.rotations import random_rotation
from training.synthesis import tabletop
from training.synthesis.backgrounds import background_files, photo_crop, procedural_background
from training.synthesis.config import SynthConfig
from training.synthesis.objects import ObjectModel
from training.synthesis.resolution import SensorMode, base_mode
from training.synthesis.sensor import SensorEffects
from training.synthesis.shading import Light
from training.synthesis.surfaces import SurfacePool

PLANE_KEY = -1000  # the unit quad of table tops and walls


@dataclass
class Instance:
    key: int  # renderer mesh key: obj_id for objects, negative for distractor shapes and scenery
    R: np.ndarray
    t: np.ndarray  # mm
    scale: float = 1.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    diffuse: float = 0.75
    specular: float = 0.15
    shininess: float = 24.0
    texture: str | None = None  # a per-frame surface texture (Frame.textures) instead of the mesh's own
    uv_scale: float = 1.0


@dataclass
class Frame:
    K: np.ndarray
    width: int  # the image size of this frame's scene (`resolution.scene_mode`)
    height: int
    objects: list[Instance]  # annotated, in gt_id order
    distractors: list[Instance]  # not annotated: unannotated models, shapes, occluders
    lights: list[Light]
    ambient: tuple[float, float, float]
    background: np.ndarray  # (H, W, 3) uint8 RGB, where nothing was rendered
    sensor: SensorEffects = field(default_factory=SensorEffects)
    scenery: list[Instance] = field(default_factory=list)  # table top and walls
    textures: dict[str, np.ndarray] = field(default_factory=dict)  # surface textures named by instances

    @property
    def instances(self) -> list[Instance]:
        return self.objects + self.distractors + self.scenery


def distractor_meshes() -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Unit-size shapes (about 1 mm across, scaled per instance): boxes, a sphere, cylinders, a torus, each
    (vertices, faces, uv) with spherical texture coordinates for the per-frame surface textures."""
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
    out = {}
    for i, mesh in enumerate(shapes):
        v = np.asarray(mesh.vertices)
        uv = np.stack([np.arctan2(v[:, 1], v[:, 0]) / (2 * math.pi) + 0.5, v[:, 2] + 0.5], axis=1)
        out[-(i + 1)] = (v, np.asarray(mesh.faces), uv)
    return out


def plane_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit quad [-0.5, 0.5]^2 in z = 0 with uv in [0, 1]^2 (scaled per instance into tables, walls)."""
    v = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
    return v, np.array([[0, 1, 2], [0, 2, 3]]), v[:, :2] + 0.5


class SceneSampler:
    """Draws frames for a fixed set of object models (and unannotated distractor models) under a SynthConfig.

    A frame is a tabletop scene (`scene.tabletop_probability`: objects resting on a textured table, maybe a
    wall behind, the camera above at a robot's or a person's elevation) or objects floating at random poses
    in front of a backdrop; distractor shapes, occluders, several lights and the sensor's effects in both."""

    def __init__(
        self,
        config: SynthConfig,
        models: list[ObjectModel],
        distractor_models: list[ObjectModel] | None = None,
        stable: dict[int, tabletop.StablePoses] | None = None,
    ) -> None:
        self.config = config
        self.models = models
        self.distractor_models = list(distractor_models or [])
        every = self.models + self.distractor_models
        self.radius = {m.obj_id: 0.5 * m.diameter for m in every}
        self.distractor_keys = sorted(distractor_meshes_keys())
        self.backgrounds = background_files(config.background)
        self.surfaces = SurfacePool(
            self.backgrounds, [m.texture for m in self.distractor_models if m.texture is not None]
        )
        self._stable: dict[int, tabletop.StablePoses] = dict(stable or {})

    def stable(self, model: ObjectModel) -> tabletop.StablePoses:
        """The model's rest poses, computed on first use (pass `stable` to share them between workers)."""
        if model.obj_id not in self._stable:
            self._stable[model.obj_id] = tabletop.stable_poses(model.vertices, model.faces)
        return self._stable[model.obj_id]

    def sample(self, rng: np.random.Generator, mode: SensorMode | None = None) -> Frame:
        """One frame at the scene's sensor `mode` (default: the `--camera` size)."""
        cfg = self.config
        sc = cfg.scene
        mode = base_mode(cfg.camera) if mode is None else mode
        w, h = mode.width, mode.height
        K = transform_intrinsics(self._intrinsics(rng), mode.transform)
        chosen = self._choose(rng, self.models, sc.min_objects, sc.max_objects, sc.allow_repeats)
        n_extra = int(rng.integers(0, sc.max_model_distractors + 1)) if self.distractor_models else 0
        extra = self._choose(rng, self.distractor_models, 0, n_extra, False)
        if rng.random() < sc.tabletop_probability:
            objects, distractors, scenery, lights = self._tabletop(rng, K, w, h, chosen, extra)
        else:
            objects, distractors, lights = self._floating(rng, K, w, h, chosen, extra)
            scenery = []
        used = sorted({i.texture for i in distractors + scenery if i.texture is not None})
        textures = {name: self.surfaces.draw(rng, 512 if name in ("table", "wall") else 256) for name in used}
        light = cfg.lighting
        ambient = rng.uniform(*light.ambient_range) * (1.0 + 0.1 * rng.uniform(-1, 1, size=3))
        return Frame(
            K=K,
            width=w,
            height=h,
            objects=objects,
            distractors=distractors,
            lights=lights,
            ambient=tuple(float(a) for a in ambient**2),  # linear light, like the shader
            background=self._background(rng, w, h),
            sensor=SensorEffects.draw(rng, cfg.post).at_scale(mode.scale),
            scenery=scenery,
            textures=textures,
        )

    # --------------------------------------------------------------------------------------------------
    def _choose(
        self, rng: np.random.Generator, pool: list[ObjectModel], lo: int, hi: int, repeats: bool
    ) -> list[ObjectModel]:
        if not pool or hi <= 0:
            return []
        n_max = hi if repeats else min(hi, len(pool))
        n = int(rng.integers(min(lo, n_max), n_max + 1))
        if repeats:
            return [pool[int(i)] for i in rng.integers(0, len(pool), size=n)]
        return [pool[int(i)] for i in rng.permutation(len(pool))[:n]]

    def _tabletop(
        self,
        rng: np.random.Generator,
        K: np.ndarray,
        w: int,
        h: int,
        chosen: list[ObjectModel],
        extra: list[ObjectModel],
    ) -> tuple[list[Instance], list[Instance], list[Instance], list[Light]]:
        sc = self.config.scene
        lo, hi = sc.tz_range_mm
        view = tabletop.sample_view(rng, sc.camera_elevation_deg, (lo, hi))
        everyone = chosen + extra
        poses = tabletop.place_objects(
            rng,
            [self.stable(m) for m in everyone],
            view,
            K,
            w,
            h,
            sc.centre_margin,
            behind_probability=sc.behind_probability,
        )
        objects, distractors = [], []
        for i, (model, pose) in enumerate(zip(everyone, poses, strict=True)):
            if pose is None:
                continue
            instance = Instance(model.obj_id, pose[0], pose[1], **self._material(rng))
            (objects if i < len(chosen) else distractors).append(instance)
        if not objects:  # nothing found a free place: fall back to a floating scene
            objects, floating_distractors, _ = self._floating(rng, K, w, h, chosen, [])
            distractors += floating_distractors
        placed = [(o.t, self.radius[o.key]) for o in objects + distractors]
        distractors += self._shapes(rng, K, w, h, placed, objects)
        size = 6.0 * view.distance_mm
        R_table, t_table = tabletop.plane_pose(view, "up", angle=rng.uniform(0, 2 * math.pi))
        tile = rng.uniform(150.0, 900.0)
        scenery = [Instance(PLANE_KEY, R_table, t_table, scale=size, texture="table", uv_scale=size / tile,
                            **self._material(rng, matte=True))]  # fmt: skip
        if rng.random() < sc.wall_probability:
            offset = rng.uniform(0.3, 1.5) * view.distance_mm
            R_wall, t_wall = tabletop.plane_pose(
                view, "wall", offset, angle=rng.uniform(-0.5, 0.5), lift_mm=0.5 * size - 1.0
            )
            wall_tile = rng.uniform(300.0, 2000.0)
            wall = Instance(PLANE_KEY, R_wall, t_wall, scale=size, texture="wall", uv_scale=size / wall_tile,
                            **self._material(rng, matte=True))  # fmt: skip
            scenery.append(wall)
        lights = self._lights(rng, up=view.R @ np.array([0.0, 0.0, 1.0]), centre=view.t)
        return objects, distractors, scenery, lights

    def _floating(
        self,
        rng: np.random.Generator,
        K: np.ndarray,
        w: int,
        h: int,
        chosen: list[ObjectModel],
        extra: list[ObjectModel],
    ) -> tuple[list[Instance], list[Instance], list[Light]]:
        sc = self.config.scene
        placed: list[tuple[np.ndarray, float]] = []
        objects, distractors = [], []
        for i, model in enumerate(chosen + extra):
            radius = self.radius[model.obj_id]
            t = self._free_position(rng, K, w, h, radius, placed, sc.tz_range_mm)
            placed.append((t, radius))
            instance = Instance(model.obj_id, random_rotation(rng), t, **self._material(rng))
            (objects if i < len(chosen) else distractors).append(instance)
        distractors += self._shapes(rng, K, w, h, placed, objects)
        centre = np.array([0.0, 0.0, 0.5 * sum(sc.tz_range_mm)])
        return objects, distractors, self._lights(rng, up=np.array([0.0, -1.0, 0.0]), centre=centre)

    def _shapes(
        self,
        rng: np.random.Generator,
        K: np.ndarray,
        w: int,
        h: int,
        placed: list[tuple[np.ndarray, float]],
        objects: list[Instance],
    ) -> list[Instance]:
        """Distractor shapes at free places, and maybe an occluder between an object and the camera."""
        sc = self.config.scene
        out = []
        for _ in range(int(rng.integers(sc.min_distractors, sc.max_distractors + 1))):
            size = rng.uniform(*sc.distractor_size_mm)
            lo, hi = sc.tz_range_mm
            t = self._free_position(rng, K, w, h, 0.5 * size, placed, (0.8 * lo, 1.2 * hi), margin=-0.1)
            placed.append((t, 0.5 * size))
            out.append(self._distractor(rng, t, size))
        if objects and rng.random() < sc.occluder_probability:
            target = objects[int(rng.integers(len(objects)))]
            r = self.radius[target.key]
            frac = rng.uniform(0.55, 0.85)
            lateral = rng.uniform(-0.8, 0.8, size=2) * r
            t = target.t * frac + np.array([lateral[0], lateral[1], 0.0])
            out.append(self._distractor(rng, t, rng.uniform(0.4, 0.9) * 2 * r * frac))
        return out

    def _lights(self, rng: np.random.Generator, up: np.ndarray, centre: np.ndarray) -> list[Light]:
        """Lamps above the scene and distant lights from the camera's side, colour temperatures drawn."""
        light = self.config.lighting
        lights = []
        for _ in range(int(rng.integers(light.num_lights[0], light.num_lights[1] + 1))):
            colour = kelvin_to_rgb(rng.uniform(*light.colour_temperature_k))
            colour = colour * (1.0 + rng.uniform(-light.light_colour_jitter, light.light_colour_jitter, 3))
            intensity = rng.uniform(*light.diffuse_range) * 1.4
            if rng.random() < light.point_light_probability:
                # A lamp 0.5-2 m above the scene centre, offset sideways by up to 1.5 m.
                lateral = rng.normal(size=3)
                lateral -= (lateral @ up) * up
                position = (
                    centre + rng.uniform(500.0, 2000.0) * up + rng.uniform(0.0, 1500.0) * _unit(lateral)
                )
                lights.append(Light(tuple(position), tuple(intensity * 1.5 * colour), point=True))
            else:
                elevation = math.radians(rng.uniform(*light.light_elevation_deg))
                azimuth = rng.uniform(0, 2 * math.pi)
                direction = (
                    math.cos(elevation) * math.cos(azimuth),
                    math.cos(elevation) * math.sin(azimuth),
                    -math.sin(elevation),
                )
                lights.append(Light(direction, tuple(intensity * colour)))
        return lights

    def _intrinsics(self, rng: np.random.Generator) -> np.ndarray:
        """The `--camera` K with this image's focal, aspect and principal-point jitter, in base pixels (the
        scene's sensor mode then maps it to its size, so the principal jitter scales with the image)."""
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

    def _material(self, rng: np.random.Generator, matte: bool = False) -> dict:
        light = self.config.lighting
        specular = float(rng.uniform(*light.specular_range)) * (0.3 if matte else 1.0)
        return {
            "diffuse": float(rng.uniform(*light.diffuse_range)),
            "specular": specular,
            "shininess": float(rng.uniform(*light.shininess_range)),
        }

    def _distractor(self, rng: np.random.Generator, t: np.ndarray, size: float) -> Instance:
        key = self.distractor_keys[int(rng.integers(len(self.distractor_keys)))]
        textured = rng.random() < 0.7
        tint = (1.0, 1.0, 1.0) if textured else tuple(float(c) for c in rng.uniform(0.1, 1.0, size=3))
        texture = f"shape{int(rng.integers(4))}" if textured else None
        return Instance(
            key, random_rotation(rng), t, scale=float(size), tint=tint, texture=texture, **self._material(rng)
        )

    def _background(self, rng: np.random.Generator, w: int, h: int) -> np.ndarray:
        """A photo crop (`--backgrounds`), a surface texture (wood, tiles, texture-map crops) or a
        procedural backdrop, behind whatever the table and walls leave uncovered."""
        import cv2

        cfg = self.config.background
        if self.backgrounds and rng.random() < cfg.image_probability:
            return photo_crop(rng, self.backgrounds, w, h)
        if rng.random() < 0.5:
            surface = self.surfaces.draw(rng, 256)
            return np.ascontiguousarray(cv2.resize(surface, (w, h), interpolation=cv2.INTER_LINEAR))
        return procedural_background(rng, w, h)


# Approximate sRGB colour of a black body (normalised to a maximum of 1) at a few temperatures.
_KELVIN_TABLE = np.array(
    [
        [2000.0, 1.0, 0.54, 0.05],
        [3000.0, 1.0, 0.71, 0.42],
        [4000.0, 1.0, 0.82, 0.64],
        [5000.0, 1.0, 0.89, 0.81],
        [6500.0, 1.0, 0.98, 0.99],
        [8000.0, 0.89, 0.91, 1.0],
        [10000.0, 0.80, 0.86, 1.0],
    ]
)


def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """Linear RGB of a light of colour temperature `kelvin`, mean 1 (so intensity stays separate)."""
    srgb = np.array([np.interp(kelvin, _KELVIN_TABLE[:, 0], _KELVIN_TABLE[:, c]) for c in (1, 2, 3)])
    linear = srgb**2
    return linear / linear.mean()


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else np.array([1.0, 0.0, 0.0])


def distractor_meshes_keys() -> list[int]:
    return [-(i + 1) for i in range(8)]
