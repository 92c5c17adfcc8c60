"""The generation loop: models -> worker processes (one GL context each) -> BOP files.

Images are the unit of work and each one is drawn from its own seed ([seed, scene_id, im_id]), so the output
is the same for any number of workers. Workers write the image files; the parent collects the annotations
and writes the per-scene JSON files.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.errors import ConfigError
from training.synthesis import writer
from training.synthesis.config import SynthConfig
from training.synthesis.objects import ObjectModel, load_mesh_folder, load_ycbv_objects
from training.synthesis.scene import Frame, SceneSampler, distractor_meshes


@dataclass
class ImageRecord:
    scene_id: int
    im_id: int
    gt: list[dict]
    camera: dict
    gt_info: list[dict]
    added_mask_px: int  # visible pixels the 3x-canvas pass missed (rasteriser rounding), folded into mask/


def load_objects(config: SynthConfig) -> tuple[list[ObjectModel], bool]:
    """The object models named by config.objects, painted; returns (models, are_they_ycbv)."""
    from training.synthesis.appearance import paint

    spec = config.objects.strip()
    if spec == "ycbv" or spec.startswith("ycbv:"):
        ids = None
        if spec.startswith("ycbv:"):
            try:
                ids = sorted({int(x) for x in spec[5:].split(",") if x.strip()})
            except ValueError as err:
                raise ConfigError(f"--objects: expected ycbv:ID,ID,..., got {spec!r}") from err
            if not ids:
                raise ConfigError(f"--objects: no object ids in {spec!r}")
        models, is_ycb = load_ycbv_objects(ids), True
    else:
        models = load_mesh_folder(spec, units=config.mesh_units, symmetries_file=config.symmetries_file)
        is_ycb = False
    for model in models:
        paint(model, seed=config.appearance_seed)
    return models, is_ycb


class ImageMaker:
    """Per-process state: the renderer with every mesh uploaded, and the scene sampler."""

    def __init__(self, config: SynthConfig, models: list[ObjectModel], split_dir: Path) -> None:
        from training.synthesis.renderer import Renderer

        self.config = config
        self.split_dir = split_dir
        cam = config.camera
        self.renderer = Renderer(cam.width, cam.height)
        for model in models:
            self.renderer.add_mesh(model.obj_id, model.vertices, model.faces, model.colors, model.normals)
        self.vertices = {m.obj_id: m.vertices for m in models}
        for key, (vertices, faces) in distractor_meshes().items():
            self.renderer.add_mesh(key, vertices, faces, np.full(vertices.shape, 255, dtype=np.uint8))
            self.vertices[key] = vertices
        self.sampler = SceneSampler(config, models)

    def make(self, scene_id: int, im_id: int) -> ImageRecord:
        rng = np.random.default_rng([self.config.seed, scene_id, im_id])
        frame = self.sampler.sample(rng)
        rgb, depth, masks, visib, infos, added = self.render_frame(frame, rng)
        scene_dir = self.split_dir / f"{scene_id:06d}"
        cam = self.config.camera
        writer.write_image_files(
            scene_dir,
            im_id,
            rgb,
            writer.depth_to_png_values(depth, cam.depth_scale),
            masks,
            visib,
            self.config.post.jpeg_quality,
        )
        gt = [writer.gt_entry(o.key, o.R, o.t) for o in frame.objects]
        return ImageRecord(scene_id, im_id, gt, writer.camera_entry(frame.K, cam.depth_scale), infos, added)

    def render_frame(self, frame: Frame, rng: np.random.Generator) -> tuple:
        """RGB (composited, with sensor effects), depth, masks, visible masks and gt_info of one frame."""
        import cv2

        from training.synthesis.renderer import projected_box

        instances = frame.instances
        out = self.renderer.render(
            [(i.key, i.R, i.t) for i in instances],
            frame.K,
            light_dir=frame.light_dir,
            light_color=frame.light_color,
            ambient=frame.ambient,
            diffuse=[i.diffuse for i in instances],
            specular=[i.specular for i in instances],
            shininess=[i.shininess for i in instances],
            tint=[i.tint for i in instances],
            scale=[i.scale for i in instances],
        )
        w, h = self.config.camera.width, self.config.camera.height
        # Instances whose projected box lies inside the image and touches no other box need no extra pass:
        # nothing can occlude them, so their full mask is their visible mask.
        boxes = []
        for inst in instances:
            boxes.append(
                projected_box(self.vertices[inst.key] * inst.scale, inst.R, inst.t, frame.K, 10 * w, 10 * h)
            )
        visib = [out.instance == i + 1 for i in range(len(frame.objects))]
        need_pass = [i for i in range(len(frame.objects)) if not _isolated_inside(i, boxes, w, h)]
        silhouettes = self.renderer.silhouettes(
            [(frame.objects[i].key, frame.objects[i].R, frame.objects[i].t) for i in need_pass], frame.K
        )
        by_index = dict(zip(need_pass, silhouettes, strict=True))
        masks, infos, added_total = [], [], 0
        for i, vis in enumerate(visib):
            if i in by_index:
                sil = by_index[i]
                mask, count, bbox = sil.mask, sil.px_count_all, sil.bbox_obj
                extra = vis & ~mask
                added = int(np.count_nonzero(extra))
                if added:  # keep mask_visib within mask exactly despite rounding between the two canvases
                    mask = mask | vis
                    count += added
                    bbox = _union_box(bbox, writer.box_of(extra))
                added_total += added
            else:
                mask, count, bbox = vis, int(np.count_nonzero(vis)), writer.box_of(vis)
            masks.append(mask)
            infos.append(writer.gt_info(mask, vis, count, bbox, out.depth))
        rgb = np.where((out.instance > 0)[:, :, None], out.rgb, frame.background)
        if frame.blur_sigma > 0:
            rgb = cv2.GaussianBlur(rgb, (0, 0), frame.blur_sigma)
        if frame.noise_std > 0.05:
            noise = rng.standard_normal(rgb.shape, dtype=np.float32) * frame.noise_std
            rgb = np.clip(rgb + noise, 0, 255).astype(np.uint8)
        return np.ascontiguousarray(rgb, dtype=np.uint8), out.depth, masks, visib, infos, added_total


def _isolated_inside(i: int, boxes: list, w: int, h: int) -> bool:
    box = boxes[i]
    if box is None:
        return False
    x0, y0, x1, y1 = box
    if x0 <= 0 or y0 <= 0 or x1 >= w or y1 >= h:  # boxes are padded by 1 px, so this is conservative
        return False
    for j, other in enumerate(boxes):
        if j == i or other is None:
            continue
        if other[0] < x1 and x0 < other[2] and other[1] < y1 and y0 < other[3]:
            return False
    return True


def _union_box(a: list[int], b: list[int]) -> list[int]:
    if a[2] < 0:
        return b
    if b[2] < 0:
        return a
    x0, y0 = min(a[0], b[0]), min(a[1], b[1])
    x1, y1 = max(a[0] + a[2], b[0] + b[2]), max(a[1] + a[3], b[1] + b[3])
    return [x0, y0, x1 - x0, y1 - y0]


# ------------------------------------------------------------------------------------------------------------
# Worker pool

_WORKER: ImageMaker | None = None


def _init_worker(
    config: SynthConfig, models: list[ObjectModel], split_dir: Path, threads: int | None
) -> None:
    global _WORKER
    if threads:
        os.environ["LP_NUM_THREADS"] = str(threads)  # read by llvmpipe when the context is created
    _WORKER = ImageMaker(config, models, split_dir)


def _release_worker() -> None:
    global _WORKER
    if _WORKER is not None:
        _WORKER.renderer.release()
        _WORKER = None


def _work(job: list[tuple[int, int]]) -> list[ImageRecord]:
    assert _WORKER is not None
    return [_WORKER.make(scene_id, im_id) for scene_id, im_id in job]


def generate(
    config: SynthConfig, out_dir: str | Path, overwrite: bool = False, progress: bool = True
) -> dict:
    """Write a whole synthetic BOP dataset; returns a summary (images, seconds, images_per_s, ...)."""
    import multiprocessing as mp

    from tqdm import tqdm

    config.validate()
    root = Path(out_dir)
    split_dir = root / config.split
    if split_dir.exists() and any(split_dir.iterdir()):
        if not overwrite:
            raise ConfigError(
                f"--out: {split_dir} already holds data; pass --overwrite or choose another folder"
            )
        shutil.rmtree(split_dir)
    start = time.perf_counter()
    models, is_ycb = load_objects(config)
    cam = config.camera
    writer.write_models(root / "models", models)
    writer.write_camera(
        root / "camera.json", cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, cam.depth_scale
    )
    for scene_id in range(config.scenes):
        writer.make_scene_dirs(split_dir / f"{scene_id:06d}")
    jobs = [(s, i) for s in range(config.scenes) for i in range(config.images_per_scene)]
    chunk = max(1, min(8, len(jobs) // (4 * config.workers) or 1))
    batches = [jobs[k : k + chunk] for k in range(0, len(jobs), chunk)]
    records: list[ImageRecord] = []
    bar = tqdm(total=len(jobs), desc="synth", unit="img", disable=not progress)
    setup_s = time.perf_counter() - start
    if config.workers == 1:
        _init_worker(config, models, split_dir, None)
        for batch in batches:
            records.extend(_work(batch))
            bar.update(len(batch))
        _release_worker()
    else:
        from training.synthesis.renderer import gl_context_created

        # fork is cheapest (models are shared copy-on-write) but only safe while this process has no GL
        # context; otherwise the workers start fresh interpreters.
        fork_ok = "fork" in mp.get_all_start_methods() and not gl_context_created()
        method = "fork" if fork_ok else "spawn"
        ctx = mp.get_context(method)
        with ctx.Pool(
            config.workers, initializer=_init_worker, initargs=(config, models, split_dir, 1)
        ) as pool:
            for result in pool.imap_unordered(_work, batches):
                records.extend(result)
                bar.update(len(result))
    bar.close()
    _write_scene_json(split_dir, records)
    elapsed = time.perf_counter() - start
    summary = {
        "images": len(jobs),
        "scenes": config.scenes,
        "split": config.split,
        "seed": config.seed,
        "workers": config.workers,
        "seconds": elapsed,
        "setup_seconds": setup_s,
        "images_per_s": len(jobs) / max(elapsed - setup_s, 1e-9),
        "mask_pixels_added": int(sum(r.added_mask_px for r in records)),
    }
    (root / "synth_config.json").write_text(
        json.dumps({"config": config.to_dict(), "objects": {m.obj_id: m.name for m in models}}, indent=2)
        + "\n"
    )
    writer.write_readme(root, models, is_ycb, summary)
    return summary


def _write_scene_json(split_dir: Path, records: list[ImageRecord]) -> None:
    scenes: dict[int, list[ImageRecord]] = {}
    for record in records:
        scenes.setdefault(record.scene_id, []).append(record)
    for scene_id, items in scenes.items():
        scene_dir = split_dir / f"{scene_id:06d}"
        writer.write_json_by_image(scene_dir / "scene_gt.json", {r.im_id: r.gt for r in items})
        writer.write_json_by_image(scene_dir / "scene_camera.json", {r.im_id: r.camera for r in items})
        writer.write_json_by_image(scene_dir / "scene_gt_info.json", {r.im_id: r.gt_info for r in items})
