"""Typed settings of the synthetic generator and its presets (`default`, and `ci`: tiny and fast).

Frozen like every config (change one with `dataclasses.replace`); each checks itself when built, so a bad
setting fails before any model loads. `model.typed_config` reads them from a mapping (the `config` of a
dataset's synth_config.json) and writes them back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from model.errors import ConfigError
from model.typed_config import to_mapping
from training.synthesis.resolution import check_resolutions

YCBV_CAMERA = (1066.778, 1067.487, 312.9869, 241.3109, 640, 480)


@dataclass(frozen=True)
class CameraConfig:
    """Nominal pinhole camera, the sensor sizes its scenes are drawn from, and its per-image jitter.

    `resolutions` empty: every image at width x height. Else each scene draws one (width, height) of the list
    and sees the nominal lens through that sensor (`training.synthesis.resolution`: field of view cropped to
    the size's aspect ratio, K scaled with it); the focal and principal-point jitter apply on top per image.
    """

    fx: float = YCBV_CAMERA[0]
    fy: float = YCBV_CAMERA[1]
    cx: float = YCBV_CAMERA[2]
    cy: float = YCBV_CAMERA[3]
    width: int = YCBV_CAMERA[4]
    height: int = YCBV_CAMERA[5]
    focal_jitter: float = 0.2  # relative, uniform in [1 - j, 1 + j]: any calibrated camera, not one
    aspect_jitter: float = 0.005  # extra relative fy/fx change
    principal_jitter_px: float = 12.0  # uniform shift of cx, cy
    depth_scale: float = 0.1  # depth PNG value * depth_scale = mm (YCB-V uses 0.1)
    resolutions: tuple[tuple[int, int], ...] = ()  # (width, height) sensor sizes drawn per scene; () = off

    def __post_init__(self) -> None:
        if self.fx <= 0 or self.fy <= 0 or self.width < 8 or self.height < 8:
            raise ConfigError(
                "camera focal lengths must be > 0 and the image at least 8x8, got "
                f"fx={self.fx}, fy={self.fy}, {self.width}x{self.height}"
            )
        if not 0.0 <= self.focal_jitter < 1.0:
            raise ConfigError(
                f"camera.focal_jitter (--camera-jitter) must lie in [0, 1), got {self.focal_jitter}"
            )
        if self.aspect_jitter < 0 or self.principal_jitter_px < 0:
            raise ConfigError("camera.aspect_jitter and camera.principal_jitter_px must be >= 0")
        if self.depth_scale <= 0:
            raise ConfigError(f"camera.depth_scale must be > 0, got {self.depth_scale}")
        check_resolutions(self)

    @classmethod
    def parse(cls, text: str) -> CameraConfig:
        """`fx,fy,cx,cy,width,height` as given to --camera, or `ycbv` for YCB-V's own camera (the
        default), so that a list of cameras can name it like any other."""
        if text.strip().lower() == "ycbv":
            return cls()
        parts = text.split(",")
        if len(parts) != 6:
            raise ConfigError(f"--camera wants fx,fy,cx,cy,width,height or ycbv; got {text!r}")
        try:
            fx, fy, cx, cy = (float(p) for p in parts[:4])
            width, height = int(parts[4]), int(parts[5])
        except ValueError as err:
            raise ConfigError(f"--camera: not a number in {text!r}") from err
        try:
            return cls(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height)
        except ConfigError as err:
            raise ConfigError(f"--camera {text!r}: {err}") from None


@dataclass(frozen=True)
class SceneConfig:
    """What goes into one image."""

    min_objects: int = 3
    max_objects: int = 6
    allow_repeats: bool = False  # the same object twice in one image (YCB-V never does)
    tz_range_mm: tuple[float, float] = (600.0, 1250.0)
    centre_margin: float = 0.05  # object centres project inside the image, this fraction away from its edges
    min_centre_gap: float = 0.35  # 3D centres at least this fraction of (r1 + r2) apart
    min_distractors: int = 1
    max_distractors: int = 4
    distractor_size_mm: tuple[float, float] = (30.0, 140.0)
    occluder_probability: float = 0.35  # per image: a distractor between an object and the camera
    tabletop_probability: float = (
        0.75  # objects resting on a textured table (else floating in front of a backdrop)
    )
    wall_probability: float = 0.6  # a textured wall behind the table
    camera_elevation_deg: tuple[float, float] = (15.0, 75.0)  # above the table plane
    max_model_distractors: int = 3  # unannotated models of the --models folder standing among the objects
    # On the table, how often an object (or model distractor) is placed just behind one already there, as
    # seen from the camera, so that it is partly hidden (0: every place uniform over the visible table).
    behind_probability: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.min_objects <= self.max_objects:
            raise ConfigError(
                "scene.min_objects/max_objects (--objects-per-image) must satisfy 1 <= min <= max, "
                f"got {self.min_objects}, {self.max_objects}"
            )
        if not 0 < self.tz_range_mm[0] <= self.tz_range_mm[1]:
            raise ConfigError(f"scene.tz_range_mm must be increasing and positive, got {self.tz_range_mm}")
        if self.max_model_distractors < 0:
            raise ConfigError(
                "scene.max_model_distractors (--model-distractors) must be >= 0, "
                f"got {self.max_model_distractors}"
            )
        low, high = self.camera_elevation_deg
        if not 0.0 < low <= high < 90.0:
            raise ConfigError(
                "scene.camera_elevation_deg (--camera-elevation) must satisfy 0 < LO <= HI < 90 degrees, "
                f"got {low:g}, {high:g}"
            )
        if not 0.0 <= self.behind_probability <= 1.0:
            raise ConfigError(
                f"scene.behind_probability (--behind) must lie in [0, 1], got {self.behind_probability}"
            )


@dataclass(frozen=True)
class LightingConfig:
    """Light and material response, drawn per image (light) and per instance (material)."""

    ambient_range: tuple[float, float] = (0.15, 0.55)
    diffuse_range: tuple[float, float] = (0.45, 0.95)
    specular_range: tuple[float, float] = (0.0, 0.45)
    shininess_range: tuple[float, float] = (4.0, 80.0)
    light_colour_jitter: float = 0.15
    light_elevation_deg: tuple[float, float] = (10.0, 85.0)  # angle above the image plane, towards the camera
    num_lights: tuple[int, int] = (1, 3)
    point_light_probability: float = 0.6  # each light: a lamp at a position (else a distant light)
    colour_temperature_k: tuple[float, float] = (2700.0, 7500.0)

    def __post_init__(self) -> None:
        if not 0 <= self.num_lights[0] <= self.num_lights[1] <= 4:
            raise ConfigError(
                f"lighting.num_lights must be an increasing range in 0..4, got {self.num_lights}"
            )


@dataclass(frozen=True)
class BackgroundConfig:
    """Procedural backgrounds, and optionally photos from a folder (used with `image_probability`)."""

    image_dir: str | None = None
    image_probability: float = 0.7


@dataclass(frozen=True)
class PostConfig:
    """Sensor effects applied to the final RGB (training.synthesis.sensor)."""

    noise_std_range: tuple[float, float] = (0.0, 4.0)  # uint8 units
    blur_probability: float = 0.3  # defocus
    max_defocus_sigma: float = 1.2
    motion_blur_probability: float = 0.15
    max_motion_px: float = 7.0
    exposure_jitter: float = 0.35  # gain in [1 / (1 + j), 1 + j]
    white_balance_jitter: float = 0.08
    gamma_jitter: float = 0.15
    jpeg_quality_range: tuple[int, int] = (70, 97)

    def __post_init__(self) -> None:
        lo, hi = self.jpeg_quality_range
        if not 1 <= lo <= hi <= 100:
            raise ConfigError(f"post.jpeg_quality_range must be 1 <= lo <= hi <= 100, got {(lo, hi)}")


@dataclass(frozen=True)
class SynthConfig:
    """Everything `tinypose synth` needs besides the output folder."""

    objects: str = "ycbv"  # "ycbv", "ycbv:1,5,13" or a folder of meshes
    models_dir: str | None = None  # textured models (BOP models folder or scan folders), see model_folders
    appearance: str = "auto"  # "auto": the models' own texture or colours; "procedural": painted
    texture_size: int = 1024
    mesh_units: str = "auto"
    symmetries_file: str | None = None  # models_info-like JSON for user meshes
    split: str = "train_synt"
    scenes: int = 1
    images_per_scene: int = 100
    seed: int = 0
    workers: int = 1
    appearance_seed: int = 0
    camera: CameraConfig = field(default_factory=CameraConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    background: BackgroundConfig = field(default_factory=BackgroundConfig)
    post: PostConfig = field(default_factory=PostConfig)

    def __post_init__(self) -> None:
        if self.scenes < 1 or self.images_per_scene < 1:
            raise ConfigError(
                f"--scenes and --images-per-scene must be >= 1, got {self.scenes}, {self.images_per_scene}"
            )
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.appearance not in ("auto", "procedural"):
            raise ConfigError(f"--appearance must be auto or procedural, got {self.appearance!r}")
        if self.texture_size < 16:
            raise ConfigError(f"--texture-size must be >= 16, got {self.texture_size}")

    def to_dict(self) -> dict[str, Any]:
        return to_mapping(self)


def preset(name: str) -> SynthConfig:
    """`default`: YCB-V camera at 640x480, 3-6 objects. `ci`: 128x96 images (K scaled by 0.2), 2-3 objects,
    few distractors, for tests that finish in seconds."""
    if name == "default":
        return SynthConfig()
    if name == "ci":
        f = 0.2
        cam = CameraConfig(
            fx=YCBV_CAMERA[0] * f,
            fy=YCBV_CAMERA[1] * f,
            cx=YCBV_CAMERA[2] * f,
            cy=YCBV_CAMERA[3] * f,
            width=128,
            height=96,
            principal_jitter_px=1.5,
        )
        scene = SceneConfig(min_objects=2, max_objects=3, min_distractors=0, max_distractors=2)
        return SynthConfig(camera=cam, scene=scene, images_per_scene=4)
    raise ConfigError(f"--preset must be 'default' or 'ci', got {name!r}")
