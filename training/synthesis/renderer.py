"""Offscreen rasteriser on the CPU: moderngl with an EGL context on Mesa's llvmpipe.

One pass renders RGB, camera-Z depth (float32, mm) and an instance-id buffer into integer/float attachments;
`silhouettes` renders each instance alone on a canvas three times the image size, which gives BOP's
un-occluded `mask/` and `px_count_all` including the part of the object outside the image.

Conventions: OpenCV camera (x right, y down, z forward), R and t map model to camera, t in mm. Pixels follow
BOP: pixel (i, j) covers [i, i+1) x [j, j+1) and is rasterised when its centre (i + 0.5, j + 0.5) is inside a
triangle. The clip matrix is built from K directly and image row v is GL row v, so `fbo.read` needs no flip
(the winding flips, so face culling stays off). The GL context is created in the constructor: in a worker
pool, construct the renderer inside each worker, after the fork.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NEAR_MM = 10.0
FAR_MM = 20000.0

MAX_LIGHTS = 4

_VERTEX_SHADER = """
#version 330
uniform mat3 u_R;
uniform vec3 u_t;
uniform float u_scale;
uniform mat4 u_proj;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
in vec2 in_uv;
out vec3 v_cam;
out vec3 v_normal;
out vec3 v_color;
out vec2 v_uv;
void main() {
    vec3 p = u_R * (u_scale * in_pos) + u_t;
    v_cam = p;
    v_normal = u_R * in_normal;
    v_color = in_color;
    v_uv = in_uv;
    gl_Position = u_proj * vec4(p, 1.0);
}
"""

# Shading happens in linear light: vertex colours and textures are sRGB-encoded like a photograph, decoded
# here, lit (Lambert + Blinn-Phong per light, linear light colours) and encoded again for the 8-bit target.
# The sRGB curve is taken as a pure gamma of 2 (square and square root): within a few grey levels of the
# exact curve, and several times cheaper than pow() on a CPU rasteriser.
_FRAGMENT_SHADER = """
#version 330
#define MAX_LIGHTS 4
uniform int u_num_lights;
uniform vec4 u_light[MAX_LIGHTS];        // xyz: direction towards the light (w = 0) or position in mm (w = 1)
uniform vec3 u_light_color[MAX_LIGHTS];  // linear intensity per channel
uniform vec3 u_ambient;
uniform vec3 u_tint;
uniform float u_diffuse;
uniform float u_specular;
uniform float u_shininess;
uniform float u_exposure;
uniform bool u_textured;
uniform vec2 u_uv_scale;
uniform sampler2D u_texture;
uniform uint u_instance;
in vec3 v_cam;
in vec3 v_normal;
in vec3 v_color;
in vec2 v_uv;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
layout(location = 2) out uint out_instance;
vec3 to_linear(vec3 c) { return c * c; }
vec3 to_srgb(vec3 c) { return sqrt(clamp(c, 0.0, 1.0)); }
void main() {
    vec3 n = normalize(v_normal);
    vec3 view = normalize(-v_cam);
    if (dot(n, view) < 0.0) n = -n;   // scans are not always consistently oriented
    vec3 albedo = v_color;
    if (u_textured) {
        vec2 st = v_uv * u_uv_scale;
        albedo *= texture(u_texture, vec2(st.x, 1.0 - st.y)).rgb;  // uv origin bottom-left, rows top-down
    }
    albedo = to_linear(albedo * u_tint);
    vec3 rgb = albedo * u_ambient;
    for (int k = 0; k < u_num_lights; ++k) {
        vec3 l = u_light[k].xyz;
        float falloff = 1.0;
        if (u_light[k].w > 0.5) {
            vec3 d = l - v_cam;
            float dist = length(d);
            l = d / max(dist, 1e-3);
            falloff = 1.0 / (1.0 + pow(dist / 1000.0, 2.0));  // mild inverse-square beyond one metre
        }
        float lambert = max(dot(n, l), 0.0);
        vec3 halfway = normalize(l + view);
        float spec = pow(max(dot(n, halfway), 0.0), u_shininess) * step(0.0, lambert);
        rgb += falloff * u_light_color[k] * (u_diffuse * lambert * albedo + u_specular * spec);
    }
    out_color = vec4(to_srgb(u_exposure * rgb), 1.0);
    out_depth = v_cam.z;
    out_instance = u_instance;
}
"""

_MASK_VERTEX_SHADER = """
#version 330
uniform mat3 u_R;
uniform vec3 u_t;
uniform float u_scale;
uniform mat4 u_proj;
in vec3 in_pos;
void main() {
    gl_Position = u_proj * vec4(u_R * (u_scale * in_pos) + u_t, 1.0);
}
"""

_MASK_FRAGMENT_SHADER = """
#version 330
layout(location = 0) out uint out_mask;
void main() { out_mask = 1u; }
"""


@dataclass
class RenderOutput:
    """rgb (H, W, 3) uint8; depth (H, W) float32 camera-Z mm, 0 = background; instance (H, W) uint16,
    0 = nothing, i + 1 = instances[i]."""

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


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


@dataclass
class Silhouette:
    """The full (un-occluded, untruncated) silhouette of one instance, from the 3x canvas.

    `mask` is the in-image part (H, W) bool; `px_count_all` counts every silhouette pixel, also outside the
    image; `bbox_obj` is BOP's unclipped [x, y, w, h] (w = xmax - xmin), [-1] * 4 when empty."""

    mask: np.ndarray
    px_count_all: int
    bbox_obj: list[int] = field(default_factory=lambda: [-1, -1, -1, -1])


def projection_from_intrinsics(
    K: np.ndarray, width: int, height: int, pixel_offset: float = 0.0
) -> np.ndarray:
    """GL clip matrix (row-major) that maps camera points to window coordinates equal to K's pixels.

    Window x = u + pixel_offset: with 0 the BOP convention holds (pixel centres at i + 0.5 in K's
    coordinates); 0.5 gives OpenCV's (centres at integers).
    """
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2] + pixel_offset
    fy, cy = K[1, 1], K[1, 2] + pixel_offset
    a = (FAR_MM + NEAR_MM) / (FAR_MM - NEAR_MM)
    b = -2.0 * FAR_MM * NEAR_MM / (FAR_MM - NEAR_MM)
    return np.array(
        [
            [2.0 * fx / width, 2.0 * s / width, 2.0 * cx / width - 1.0, 0.0],
            [0.0, 2.0 * fy / height, 2.0 * cy / height - 1.0, 0.0],
            [0.0, 0.0, a, b],
            [0.0, 0.0, 1.0, 0.0],
        ],
        dtype=np.float64,
    )


@dataclass
class _Mesh:
    vao: object
    mask_vao: object
    vertices: np.ndarray  # (V, 3) float32 mm, kept for projected bounding boxes
    buffers: list = field(default_factory=list)
    texture: object | None = None  # moderngl.Texture of the mesh's own UV map


def gl_context_created() -> bool:
    """Whether this process has made a GL context: forking it then can deadlock llvmpipe's threads."""
    return Renderer.contexts_created > 0


class Renderer:
    """moderngl EGL offscreen renderer on Mesa llvmpipe; OpenCV camera; BOP pixel convention."""

    contexts_created = 0

    def __init__(self, width: int, height: int, pixel_offset: float = 0.0) -> None:
        import moderngl

        self.width, self.height = int(width), int(height)
        self.pixel_offset = float(pixel_offset)
        self.ctx = moderngl.create_standalone_context(backend="egl")
        Renderer.contexts_created += 1
        self.ctx.enable(moderngl.DEPTH_TEST)
        self._program = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self._mask_program = self.ctx.program(
            vertex_shader=_MASK_VERTEX_SHADER, fragment_shader=_MASK_FRAGMENT_SHADER
        )
        size = (self.width, self.height)
        self._fbo = self.ctx.framebuffer(
            color_attachments=[
                self.ctx.renderbuffer(size, components=4, dtype="f1"),
                self.ctx.renderbuffer(size, components=1, dtype="f4"),
                self.ctx.renderbuffer(size, components=1, dtype="u2"),
            ],
            depth_attachment=self.ctx.depth_renderbuffer(size),
        )
        self._mask_fbo = None  # the 3x canvas, made on first use
        self._meshes: dict[int, _Mesh] = {}
        self._textures: dict[str, object] = {}

    # ------------------------------------------------------------------------------------------------
    def add_mesh(
        self,
        key: int,
        vertices_mm: np.ndarray,
        faces: np.ndarray,
        colors: np.ndarray | None = None,
        normals: np.ndarray | None = None,
        uv: np.ndarray | None = None,
        texture: np.ndarray | None = None,
    ) -> None:
        """Upload a triangle mesh: colors (V, 3) uint8 sRGB per vertex (grey when None, white when textured),
        normals (V, 3); `uv` (V, 2) texture coordinates (origin bottom-left, as in OBJ/PLY) for its own
        `texture` (H, W, 3) uint8 sRGB image, filtered with mipmaps, or for the named textures instances
        pick per frame."""
        vertices = np.ascontiguousarray(vertices_mm, dtype=np.float32)
        faces = np.ascontiguousarray(faces, dtype=np.int32)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"mesh {key}: vertices must be (V, 3) and faces (F, 3)")
        if texture is not None and uv is None:
            raise ValueError(f"mesh {key}: a texture needs uv coordinates")
        if colors is None:
            colors = np.full(vertices.shape, 255 if texture is not None else 180, dtype=np.uint8)
        colors = np.ascontiguousarray(colors, dtype=np.uint8)
        if normals is None:
            normals = vertex_normals(vertices, faces)
        normals = np.ascontiguousarray(normals, dtype=np.float32)
        uv = np.zeros((len(vertices), 2), np.float32) if uv is None else np.ascontiguousarray(uv, np.float32)
        if uv.shape != (len(vertices), 2):
            raise ValueError(f"mesh {key}: uv must be (V, 2), got {uv.shape}")
        if key in self._meshes:
            self.release_mesh(key)
        ctx = self.ctx
        buffers = [ctx.buffer(a.tobytes()) for a in (vertices, normals, colors, uv, faces)]
        vbo_pos, vbo_nrm, vbo_col, vbo_uv, ibo = buffers
        vao = ctx.vertex_array(
            self._program,
            [
                (vbo_pos, "3f", "in_pos"),
                (vbo_nrm, "3f", "in_normal"),
                (vbo_col, "3f1", "in_color"),
                (vbo_uv, "2f", "in_uv"),
            ],
            index_buffer=ibo,
            index_element_size=4,
        )
        mask_vao = ctx.vertex_array(
            self._mask_program, [(vbo_pos, "3f", "in_pos")], index_buffer=ibo, index_element_size=4
        )
        mesh = _Mesh(vao=vao, mask_vao=mask_vao, vertices=vertices, buffers=buffers)
        if texture is not None:
            mesh.texture = self._make_texture(texture)
        self._meshes[key] = mesh

    def set_texture(self, name: str, image: np.ndarray) -> None:
        """Create or replace a named texture (H, W, 3) uint8 sRGB, repeated beyond [0, 1], for instances
        that name it in `Shading.texture` (table tops, walls, distractors)."""
        old = self._textures.get(name)
        image = np.ascontiguousarray(image, dtype=np.uint8)
        if old is not None and old.size == (image.shape[1], image.shape[0]):
            old.write(image.tobytes())
            old.build_mipmaps()
            return
        if old is not None:
            old.release()
        self._textures[name] = self._make_texture(image)

    def _make_texture(self, image: np.ndarray) -> object:
        import moderngl

        image = np.ascontiguousarray(image, dtype=np.uint8)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"a texture must be (H, W, 3) uint8, got {image.shape}")
        texture = self.ctx.texture((image.shape[1], image.shape[0]), 3, image.tobytes(), alignment=1)
        texture.repeat_x = texture.repeat_y = True
        texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        texture.build_mipmaps()
        return texture

    def release_mesh(self, key: int) -> None:
        mesh = self._meshes.pop(key)
        mesh.vao.release()
        mesh.mask_vao.release()
        for buffer in mesh.buffers:
            buffer.release()
        if mesh.texture is not None:
            mesh.texture.release()

    def has_mesh(self, key: int) -> bool:
        return key in self._meshes

    # ------------------------------------------------------------------------------------------------
    def render(
        self,
        instances: list[tuple[int, np.ndarray, np.ndarray]],
        K: np.ndarray,
        instance_ids: list[int] | None = None,
        **shading: object,
    ) -> RenderOutput:
        """Render instances (mesh key, R model->camera, t mm); Shading fields may be given as keywords.

        Instance i writes `instance_ids[i]` (default i + 1) into the instance buffer; 0 is nothing."""
        if len(instances) > 65534:
            raise ValueError("at most 65534 instances per frame")
        look = Shading(**shading)
        n = len(instances)
        ids = list(range(1, n + 1)) if instance_ids is None else [int(i) for i in instance_ids]
        if len(ids) != n:
            raise ValueError(f"{len(ids)} instance ids for {n} instances")
        self._fbo.use()
        # Clear to zero: glClear's colour goes to every attachment, and depth and instance must be 0 there.
        self._fbo.clear(depth=1.0)
        prog = self._program
        prog["u_proj"].write(
            _column_major(projection_from_intrinsics(K, self.width, self.height, self.pixel_offset))
        )
        lights = look.light_list()
        packed = np.zeros((MAX_LIGHTS, 4), np.float32)
        colours = np.zeros((MAX_LIGHTS, 3), np.float32)
        for k, light in enumerate(lights):
            v = np.asarray(light.vector, dtype=np.float64)
            packed[k, :3] = v if light.point else v / max(np.linalg.norm(v), 1e-12)
            packed[k, 3] = 1.0 if light.point else 0.0
            colours[k] = light.color
        prog["u_num_lights"].value = len(lights)
        prog["u_light"].write(packed.tobytes())
        prog["u_light_color"].write(colours.tobytes())
        prog["u_ambient"].value = tuple(float(c) for c in look.ambient)
        prog["u_exposure"].value = float(look.exposure)
        prog["u_texture"].value = 0
        for i, (key, R, t) in enumerate(instances):
            mesh = self._meshes[key]
            name = _per_instance_item(look.texture, i, n)
            texture = self._textures[name] if name is not None else mesh.texture
            prog["u_textured"].value = texture is not None
            if texture is not None:
                texture.use(location=0)
            prog["u_uv_scale"].value = (float(_per_instance(look.uv_scale, i, n)),) * 2
            prog["u_R"].write(_column_major(np.asarray(R, dtype=np.float64)))
            prog["u_t"].value = tuple(float(v) for v in np.asarray(t, dtype=np.float64).reshape(3))
            prog["u_scale"].value = float(_per_instance(look.scale, i, n))
            prog["u_diffuse"].value = float(_per_instance(look.diffuse, i, n))
            prog["u_specular"].value = float(_per_instance(look.specular, i, n))
            prog["u_shininess"].value = float(_per_instance(look.shininess, i, n))
            prog["u_tint"].value = tuple(float(c) for c in _per_instance_vec(look.tint, i, n))
            prog["u_instance"].value = ids[i]
            mesh.vao.render()
        h, w = self.height, self.width
        rgb = np.frombuffer(self._fbo.read(components=3, attachment=0, dtype="f1"), dtype=np.uint8)
        depth = np.frombuffer(self._fbo.read(components=1, attachment=1, dtype="f4"), dtype=np.float32)
        inst = np.frombuffer(self._fbo.read(components=1, attachment=2, dtype="u2"), dtype=np.uint16)
        rgb = rgb.reshape(h, w, 3).copy()
        inst = inst.reshape(h, w)
        if any(look.background):
            rgb[inst == 0] = np.asarray(look.background, dtype=np.uint8)
        return RenderOutput(rgb=rgb, depth=depth.reshape(h, w).copy(), instance=inst)

    def render_depth(self, key: int, R: np.ndarray, t_mm: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Camera-Z depth (H, W) float32 in mm of one mesh alone, 0 where it is absent (for VSD)."""
        return self.render([(key, R, t_mm)], K).depth

    # ------------------------------------------------------------------------------------------------
    def silhouettes(
        self,
        instances: list[tuple[int, np.ndarray, np.ndarray]],
        K: np.ndarray,
        scales: list[float] | None = None,
    ) -> list[Silhouette]:
        """Each instance rendered alone on a 3W x 3H canvas (principal point shifted by (W, H)), as
        bop_toolkit's calc_gt_info does; only the instance's projected bounding box is cleared and read."""
        w, h = self.width, self.height
        if self._mask_fbo is None:
            size = (3 * w, 3 * h)
            self._mask_fbo = self.ctx.framebuffer(
                color_attachments=[self.ctx.renderbuffer(size, components=1, dtype="u1")]
            )
        K_big = np.asarray(K, dtype=np.float64).copy()
        K_big[0, 2] += w
        K_big[1, 2] += h
        fbo = self._mask_fbo
        fbo.use()
        prog = self._mask_program
        prog["u_proj"].write(
            _column_major(projection_from_intrinsics(K_big, 3 * w, 3 * h, self.pixel_offset))
        )
        out = []
        for i, (key, R, t) in enumerate(instances):
            scale = 1.0 if scales is None else float(scales[i])
            mesh = self._meshes[key]
            box = projected_box(mesh.vertices * scale, R, t, K_big, 3 * w, 3 * h, self.pixel_offset)
            if box is None:
                out.append(Silhouette(mask=np.zeros((h, w), dtype=bool), px_count_all=0))
                continue
            x0, y0, x1, y1 = box
            viewport = (x0, y0, x1 - x0, y1 - y0)
            fbo.scissor = viewport
            fbo.clear(viewport=viewport)
            prog["u_R"].write(_column_major(np.asarray(R, dtype=np.float64)))
            prog["u_t"].value = tuple(float(v) for v in np.asarray(t, dtype=np.float64).reshape(3))
            prog["u_scale"].value = scale
            mesh.mask_vao.render()
            fbo.scissor = None
            crop = np.frombuffer(fbo.read(viewport=viewport, components=1, dtype="u1"), dtype=np.uint8)
            crop = crop.reshape(y1 - y0, x1 - x0) > 0
            out.append(_silhouette_from_crop(crop, x0, y0, w, h))
        self._fbo.use()
        return out

    def release(self) -> None:
        """Free the GL context (the process may also simply exit)."""
        self.ctx.release()


def _silhouette_from_crop(crop: np.ndarray, x0: int, y0: int, w: int, h: int) -> Silhouette:
    ys, xs = np.nonzero(crop)
    mask = np.zeros((h, w), dtype=bool)
    if len(xs) == 0:
        return Silhouette(mask=mask, px_count_all=0)
    xs = xs + x0 - w  # image coordinates
    ys = ys + y0 - h
    inside = (xs >= 0) & (xs < w) & (ys >= 0) & (ys < h)
    mask[ys[inside], xs[inside]] = True
    xmin, xmax, ymin, ymax = int(xs.min()), int(xs.max()), int(ys.min()), int(ys.max())
    return Silhouette(mask=mask, px_count_all=int(len(xs)), bbox_obj=[xmin, ymin, xmax - xmin, ymax - ymin])


def projected_box(
    vertices: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    pixel_offset: float = 0.0,
) -> tuple[int, int, int, int] | None:
    """Integer pixel box [x0, x1) x [y0, y1) that surely contains the rasterised mesh, clipped to the canvas;
    None when it is empty or the mesh reaches behind the near plane."""
    cam = vertices @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64).reshape(1, 3)
    z = cam[:, 2]
    if np.any(z <= NEAR_MM):
        return (0, 0, width, height) if np.any(z > NEAR_MM) else None
    uv = cam[:, :2] / z[:, None]
    u = K[0, 0] * uv[:, 0] + K[0, 1] * uv[:, 1] + K[0, 2] + pixel_offset
    v = K[1, 1] * uv[:, 1] + K[1, 2] + pixel_offset
    x0 = max(int(np.floor(u.min())) - 1, 0)
    y0 = max(int(np.floor(v.min())) - 1, 0)
    x1 = min(int(np.ceil(u.max())) + 1, width)
    y1 = min(int(np.ceil(v.max())) + 1, height)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (unit length; zero-area neighbourhoods get +z)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normals = np.zeros_like(v)
    for k in range(3):
        np.add.at(normals, f[:, k], face_n)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-12), np.array([0.0, 0.0, 1.0]))
    return normals.astype(np.float32)


def _column_major(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(np.asarray(m, dtype=np.float32).T).tobytes()


def _per_instance(value: float | list[float], i: int, n: int) -> float:
    if isinstance(value, list | tuple | np.ndarray):
        if len(value) != n:
            raise ValueError(f"per-instance shading list has {len(value)} entries for {n} instances")
        return float(value[i])
    return float(value)


def _per_instance_item(value: object, i: int, n: int) -> object:
    if isinstance(value, list | tuple):
        if len(value) != n:
            raise ValueError(f"per-instance list has {len(value)} entries for {n} instances")
        return value[i]
    return value


def _per_instance_vec(value: object, i: int, n: int) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 2:
        if len(arr) != n:
            raise ValueError(f"per-instance tint has {len(arr)} entries for {n} instances")
        arr = arr[i]
    return (float(arr[0]), float(arr[1]), float(arr[2]))
