"""What the renderer's main pass is told about light and materials: lights, per-frame and per-instance values.

A per-instance value may be given once for every instance or as a sequence with one entry per instance;
`per_instance`, `per_instance_item` and `per_instance_vec` pick instance i's entry and say clearly when a
sequence has the wrong length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from training.synthesis.shaders import MAX_LIGHTS


@dataclass(frozen=True)
class Light:
    """One light in the camera frame: a direction towards the light (`point=False`) or a position in mm,
    with a linear RGB intensity."""

    vector: tuple[float, float, float]
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    point: bool = False


@dataclass
class Shading:
    """Lighting of one frame; per-instance material values may be given as sequences (one per instance).

    `lights` (up to MAX_LIGHTS) replaces the single directional `light_dir`/`light_color` when given.
    `texture` names, per instance, a texture set with `Renderer.set_texture` that replaces the mesh's own
    (None keeps it); `uv_scale` repeats a texture over large surfaces."""

    light_dir: tuple[float, float, float] = (0.0, -0.5, -1.0)
    light_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    lights: list[Light] | None = None
    ambient: tuple[float, float, float] = (0.35, 0.35, 0.35)
    exposure: float = 1.0
    diffuse: float | list[float] = 0.75
    specular: float | list[float] = 0.15
    shininess: float | list[float] = 24.0
    tint: tuple[float, float, float] | list[tuple[float, float, float]] = (1.0, 1.0, 1.0)
    scale: float | list[float] = 1.0
    texture: str | None | list[str | None] = None
    uv_scale: float | list[float] = 1.0
    background: tuple[int, int, int] = (0, 0, 0)

    def light_list(self) -> list[Light]:
        if self.lights is not None:
            if len(self.lights) > MAX_LIGHTS:
                raise ValueError(f"at most {MAX_LIGHTS} lights, got {len(self.lights)}")
            return list(self.lights)
        return [Light(tuple(self.light_dir), tuple(self.light_color))]


def pack_lights(lights: list[Light]) -> tuple[np.ndarray, np.ndarray]:
    """The shader's light uniforms: (MAX_LIGHTS, 4) float32 unit directions (w = 0) or positions (w = 1),
    and (MAX_LIGHTS, 3) float32 colours; unused slots are zero."""
    packed = np.zeros((MAX_LIGHTS, 4), np.float32)
    colours = np.zeros((MAX_LIGHTS, 3), np.float32)
    for k, light in enumerate(lights):
        v = np.asarray(light.vector, dtype=np.float64)
        packed[k, :3] = v if light.point else v / max(np.linalg.norm(v), 1e-12)
        packed[k, 3] = 1.0 if light.point else 0.0
        colours[k] = light.color
    return packed, colours


def per_instance(value: float | list[float], i: int, n: int) -> float:
    """Instance i's number of a value given once or per instance."""
    if isinstance(value, list | tuple | np.ndarray):
        if len(value) != n:
            raise ValueError(f"per-instance shading list has {len(value)} entries for {n} instances")
        return float(value[i])
    return float(value)


def per_instance_item(value: object, i: int, n: int) -> object:
    """Instance i's entry (a texture name or None) of a value given once or per instance."""
    if isinstance(value, list | tuple):
        if len(value) != n:
            raise ValueError(f"per-instance list has {len(value)} entries for {n} instances")
        return value[i]
    return value


def per_instance_vec(value: object, i: int, n: int) -> tuple[float, float, float]:
    """Instance i's RGB triple of a triple given once or a sequence of triples."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 2:
        if len(arr) != n:
            raise ValueError(f"per-instance tint has {len(arr)} entries for {n} instances")
        arr = arr[i]
    return (float(arr[0]), float(arr[1]), float(arr[2]))
