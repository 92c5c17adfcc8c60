"""Offscreen rasteriser on the CPU: moderngl with an EGL context on Mesa's llvmpipe.

One pass renders RGB, camera-Z depth (float32, mm) and an instance-id buffer into integer/float attachments;
`silhouettes` renders each instance alone on a canvas three times the image size, which gives BOP's
un-occluded `mask/` and `px_count_all` including the part of the object outside the image. `use_size`
switches the image size (the scenes of `--resolutions`); each size keeps its own framebuffers.

Conventions: OpenCV camera (x right, y down, z forward), R and t map model to camera, t in mm, BOP's pixels
(`projection.py`). The programs are in `shaders.py`, the light and material values in `shading.py`. On
llvmpipe a small triangle costs more than its pixels, so back faces of meshes that are closed and wound
outwards (`mesh_geometry.is_closed_outward`) are skipped: each such mesh costs about half, and the image stays
the same but where a scanned surface folds through itself (a few pixels per image). The GL context is created
in the constructor: in a worker pool, construct the renderer inside each worker, after the fork.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from training.mesh_geometry import is_closed_outward, vertex_normals
from training.synthesis.projection import (
    FRONT_FACE,
    column_major,
    projected_box,
    projection_from_intrinsics,
)
from training.synthesis.shaders import MAIN_FRAGMENT, MAIN_VERTEX, MASK_FRAGMENT, MASK_VERTEX
from training.synthesis.shading import (
    Light,
    Shading,
    pack_lights,
    per_instance,
    per_instance_item,
    per_instance_vec,
)

__all__ = [
    "Light",
    "Renderer",
    "RenderOutput",
    "Shading",
    "Silhouette",
    "gl_context_created",
    "projected_box",
]


@dataclass
class RenderOutput:
    """rgb (H, W, 3) uint8; depth (H, W) float32 camera-Z mm, 0 = background; instance (H, W) uint16,
    0 = nothing, i + 1 = instances[i]."""

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


@dataclass
class Silhouette:
    """The full (un-occluded, untruncated) silhouette of one instance, from the 3x canvas.

    `mask` is the in-image part (H, W) bool; `px_count_all` counts every silhouette pixel, also outside the
    image; `bbox_obj` is BOP's unclipped [x, y, w, h] (w = xmax - xmin), [-1] * 4 when empty."""

    mask: np.ndarray
    px_count_all: int
    bbox_obj: list[int] = field(default_factory=lambda: [-1, -1, -1, -1])


@dataclass
class _Target:
    """The framebuffers of one image size: the main pass and, made on first use, the 3x silhouette canvas.

    The attachments are kept to be released with them (moderngl frees a framebuffer, not its
    renderbuffers)."""

    fbo: object
    attachments: list
    mask_fbo: object | None = None
    mask_attachment: object | None = None

    def release(self) -> None:
        for item in [self.fbo, self.mask_fbo, self.mask_attachment, *self.attachments]:
            if item is not None:
                item.release()


@dataclass
class _Mesh:
    vao: object
    mask_vao: object
    vertices: np.ndarray  # (V, 3) float32 mm, kept for projected bounding boxes
    buffers: list = field(default_factory=list)
    texture: object | None = None  # moderngl.Texture of the mesh's own UV map
    cull: bool = False  # back faces skipped (the mesh is closed and wound outwards)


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
        self.ctx.front_face = FRONT_FACE
        self.ctx.cull_face = "back"
        self._culling = False
        self._program = self.ctx.program(vertex_shader=MAIN_VERTEX, fragment_shader=MAIN_FRAGMENT)
        self._mask_program = self.ctx.program(vertex_shader=MASK_VERTEX, fragment_shader=MASK_FRAGMENT)
        self._targets: dict[tuple[int, int], _Target] = {}
        self._target = self._make_target(self.width, self.height)
        self._meshes: dict[int, _Mesh] = {}
        self._textures: dict[str, object] = {}

    def use_size(self, width: int, height: int) -> None:
        """Render the following frames at width x height (a scene's sensor mode).

        Each size gets its framebuffers once and keeps them until `release`, so alternating between the few
        sizes of `--resolutions` allocates nothing per frame; meshes and textures are shared by all sizes."""
        width, height = int(width), int(height)
        if (width, height) == (self.width, self.height):
            return
        if min(width, height) < 1:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        target = self._targets.get((width, height))
        self._target = target if target is not None else self._make_target(width, height)
        self.width, self.height = width, height
        self._target.fbo.use()

    def _make_target(self, width: int, height: int) -> _Target:
        size = (width, height)
        attachments = [
            self.ctx.renderbuffer(size, components=4, dtype="f1"),
            self.ctx.renderbuffer(size, components=1, dtype="f4"),
            self.ctx.renderbuffer(size, components=1, dtype="u2"),
            self.ctx.depth_renderbuffer(size),
        ]
        fbo = self.ctx.framebuffer(color_attachments=attachments[:3], depth_attachment=attachments[3])
        target = _Target(fbo=fbo, attachments=attachments)
        self._targets[size] = target
        return target

    def sizes(self) -> list[tuple[int, int]]:
        """The (width, height) of every framebuffer set made so far."""
        return sorted(self._targets)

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
        cull_back_faces: bool | None = None,
    ) -> None:
        """Upload a triangle mesh: colors (V, 3) uint8 sRGB per vertex (grey when None, white when textured),
        normals (V, 3); `uv` (V, 2) texture coordinates (origin bottom-left, as in OBJ/PLY) for its own
        `texture` (H, W, 3) uint8 sRGB image, filtered with mipmaps, or for the named textures instances
        pick per frame. `cull_back_faces`: None skips back faces when the mesh is closed and wound outwards
        (`mesh_geometry.is_closed_outward`), True or False decides it."""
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
        if cull_back_faces is None:
            cull_back_faces = is_closed_outward(vertices, faces)
        mesh = _Mesh(vao=vao, mask_vao=mask_vao, vertices=vertices, buffers=buffers, cull=cull_back_faces)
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

    def culls_back_faces(self, key: int) -> bool:
        """Whether mesh `key` is drawn without its back faces."""
        return self._meshes[key].cull

    def _draw(self, mesh: _Mesh, vao: object) -> None:
        if mesh.cull != self._culling:
            import moderngl

            (self.ctx.enable if mesh.cull else self.ctx.disable)(moderngl.CULL_FACE)
            self._culling = mesh.cull
        vao.render()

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
        fbo = self._target.fbo
        fbo.use()
        # Clear to zero: glClear's colour goes to every attachment, and depth and instance must be 0 there.
        fbo.clear(depth=1.0)
        prog = self._program
        prog["u_proj"].write(
            column_major(projection_from_intrinsics(K, self.width, self.height, self.pixel_offset))
        )
        lights = look.light_list()
        packed, colours = pack_lights(lights)
        prog["u_num_lights"].value = len(lights)
        prog["u_light"].write(packed.tobytes())
        prog["u_light_color"].write(colours.tobytes())
        prog["u_ambient"].value = tuple(float(c) for c in look.ambient)
        prog["u_exposure"].value = float(look.exposure)
        prog["u_texture"].value = 0
        for i, (key, R, t) in enumerate(instances):
            mesh = self._meshes[key]
            name = per_instance_item(look.texture, i, n)
            texture = self._textures[name] if name is not None else mesh.texture
            prog["u_textured"].value = texture is not None
            if texture is not None:
                texture.use(location=0)
            prog["u_uv_scale"].value = (float(per_instance(look.uv_scale, i, n)),) * 2
            prog["u_R"].write(column_major(np.asarray(R, dtype=np.float64)))
            prog["u_t"].value = tuple(float(v) for v in np.asarray(t, dtype=np.float64).reshape(3))
            prog["u_scale"].value = float(per_instance(look.scale, i, n))
            prog["u_diffuse"].value = float(per_instance(look.diffuse, i, n))
            prog["u_specular"].value = float(per_instance(look.specular, i, n))
            prog["u_shininess"].value = float(per_instance(look.shininess, i, n))
            prog["u_tint"].value = tuple(float(c) for c in per_instance_vec(look.tint, i, n))
            prog["u_instance"].value = ids[i]
            self._draw(mesh, mesh.vao)
        h, w = self.height, self.width
        rgb = np.frombuffer(fbo.read(components=3, attachment=0, dtype="f1"), dtype=np.uint8)
        depth = np.frombuffer(fbo.read(components=1, attachment=1, dtype="f4"), dtype=np.float32)
        inst = np.frombuffer(fbo.read(components=1, attachment=2, dtype="u2"), dtype=np.uint16)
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
        target = self._target
        if target.mask_fbo is None:
            target.mask_attachment = self.ctx.renderbuffer((3 * w, 3 * h), components=1, dtype="u1")
            target.mask_fbo = self.ctx.framebuffer(color_attachments=[target.mask_attachment])
        K_big = np.asarray(K, dtype=np.float64).copy()
        K_big[0, 2] += w
        K_big[1, 2] += h
        fbo = target.mask_fbo
        fbo.use()
        prog = self._mask_program
        prog["u_proj"].write(column_major(projection_from_intrinsics(K_big, 3 * w, 3 * h, self.pixel_offset)))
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
            prog["u_R"].write(column_major(np.asarray(R, dtype=np.float64)))
            prog["u_t"].value = tuple(float(v) for v in np.asarray(t, dtype=np.float64).reshape(3))
            prog["u_scale"].value = scale
            self._draw(mesh, mesh.mask_vao)
            fbo.scissor = None
            crop = np.frombuffer(fbo.read(viewport=viewport, components=1, dtype="u1"), dtype=np.uint8)
            crop = crop.reshape(y1 - y0, x1 - x0) > 0
            out.append(_silhouette_from_crop(crop, x0, y0, w, h))
        target.fbo.use()
        return out

    def release(self) -> None:
        """Free the framebuffers of every size and the GL context (the process may also simply exit)."""
        for target in self._targets.values():
            target.release()
        self._targets.clear()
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
