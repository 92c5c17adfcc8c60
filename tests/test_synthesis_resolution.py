"""Per-scene sensor sizes of the synthetic generator (`--resolutions`): sizes, K, geometry, determinism."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pytest.importorskip("trimesh")
pytest.importorskip("moderngl")

from model.camera import intrinsics_from_params, scale_translate, transform_intrinsics  # noqa: E402
from model.errors import ConfigError  # noqa: E402
from training.synthesis.config import CameraConfig, SynthConfig, preset  # noqa: E402
from training.synthesis.generate import generate  # noqa: E402
from training.synthesis.resolution import parse_resolutions, scene_mode  # noqa: E402

# The ci camera is 128x96; the list holds it, the same aspect ratio larger, 16:9 and portrait. Seed 4 draws
# each of them once in four scenes.
SIZES = ((128, 96), (160, 120), (160, 90), (96, 128))
SEED = 4


def _config(images: int = 1, still: bool = False, sizes: tuple = SIZES, workers: int = 1) -> SynthConfig:
    base = preset("ci")
    camera = replace(base.camera, resolutions=sizes)
    if still:
        camera = replace(camera, focal_jitter=0.0, aspect_jitter=0.0, principal_jitter_px=0.0)
    return replace(
        base,
        objects="ycbv:2,4,13",
        seed=SEED,
        scenes=4,
        images_per_scene=images,
        camera=camera,
        workers=workers,
    )


@pytest.fixture(scope="module")
def still(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Sizes on, camera jitter off: per-image K is the scene's transform of the base K exactly."""
    root = tmp_path_factory.mktemp("res_still")
    generate(_config(still=True), root, progress=False)
    return root


@pytest.fixture(scope="module")
def jittered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Sizes on with the ci preset's per-image jitter on top."""
    root = tmp_path_factory.mktemp("res_jitter")
    generate(_config(images=2), root, progress=False)
    return root


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


def _scenes(root: Path) -> list[Path]:
    return sorted(p for p in (root / "train_synt").iterdir() if p.is_dir())


def _image_size(path: Path) -> tuple[int, int]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    return image.shape[1], image.shape[0]


def _data_files(root: Path) -> list[Path]:
    return sorted(p.relative_to(root) for p in (root / "train_synt").rglob("*") if p.is_file())


def test_parse_and_check_resolutions() -> None:
    assert parse_resolutions("640x480, 848X480,1280x720") == ((640, 480), (848, 480), (1280, 720))
    for bad in ("640x480x3", "640*480", "wide", ","):
        with pytest.raises(ConfigError, match="--resolutions"):
            parse_resolutions(bad)
    with pytest.raises(ConfigError, match="8..4096"):
        CameraConfig(resolutions=((640, 4), (640, 480)))
    with pytest.raises(ConfigError, match="outside the image"):  # principal point far off the centre
        CameraConfig(cx=600.0, width=640, height=480, resolutions=((160, 480),))


def test_cli_flag_sets_the_list_and_defaults_off() -> None:
    import tinypose

    parser = tinypose.build_parser()
    from training.synthesis.command import config_from_args

    args = parser.parse_args(["synth", "--out", "x", "--resolutions", "640x480,1280x720"])
    assert config_from_args(args).camera.resolutions == ((640, 480), (1280, 720))
    assert config_from_args(parser.parse_args(["synth", "--out", "x"])).camera.resolutions == ()


def test_images_have_the_drawn_sizes(still: Path, jittered: Path) -> None:
    for root, config in ((still, _config(still=True)), (jittered, _config(images=2))):
        seen = set()
        for scene in _scenes(root):
            mode = scene_mode(config.camera, SEED, int(scene.name))
            size = (mode.width, mode.height)
            seen.add(size)
            for folder in ("rgb", "depth", "mask", "mask_visib"):
                files = sorted((scene / folder).iterdir())
                assert files, (scene, folder)
                assert {_image_size(p) for p in files} == {size}, (scene, folder)
        assert seen == set(SIZES), "seed 4 should draw every size of the list in four scenes"
    readme = (still / "README.md").read_text()
    assert "Image sizes vary by scene" in readme and "160x90 (1 scene)" in readme
    assert _json(still / "camera.json")["width"] == 128  # the base camera


def test_K_is_the_shared_transform_of_the_base_K(still: Path) -> None:
    cam = preset("ci").camera
    base_K = intrinsics_from_params(cam.fx, cam.fy, cam.cx, cam.cy)
    for scene in _scenes(still):
        width, height = _image_size(scene / "rgb" / "000000.jpg")
        # The base view cropped, centred, to the new aspect ratio and scaled: written out here by hand.
        s = max(width / cam.width, height / cam.height)
        A = scale_translate(s, s, (width - s * cam.width) / 2, (height - s * cam.height) / 2)
        expected = transform_intrinsics(base_K, A)
        for entry in _json(scene / "scene_camera.json").values():
            K = np.asarray(entry["cam_K"]).reshape(3, 3)
            np.testing.assert_allclose(K, expected, rtol=0, atol=1e-9)
            assert K[0, 0] / K[1, 1] == pytest.approx(cam.fx / cam.fy, rel=1e-12)


def test_projected_model_points_fall_on_the_masks(still: Path, jittered: Path) -> None:
    import trimesh

    from training.synthesis.writer import box_of

    checked: dict[tuple[int, int], int] = {}
    for root in (still, jittered):
        vertices = {
            int(p.stem[4:]): np.asarray(trimesh.load(p, process=False).vertices)
            for p in (root / "models").glob("obj_*.ply")
        }
        for scene in _scenes(root):
            gt, cams, infos = (_json(scene / f"scene_{n}.json") for n in ("gt", "camera", "gt_info"))
            for key, objects in gt.items():
                im = int(key)
                K = np.asarray(cams[key]["cam_K"]).reshape(3, 3)
                depth = cv2.imread(str(scene / "depth" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
                h, w = depth.shape
                for gt_id, (entry, info) in enumerate(zip(objects, infos[key], strict=True)):
                    name = f"{im:06d}_{gt_id:06d}.png"
                    mask = cv2.imread(str(scene / "mask" / name), cv2.IMREAD_UNCHANGED) > 0
                    visib = cv2.imread(str(scene / "mask_visib" / name), cv2.IMREAD_UNCHANGED) > 0
                    assert info["px_count_visib"] == int(visib.sum())
                    assert info["bbox_visib"] == box_of(visib)
                    assert not np.any(visib & ~mask) and np.all(depth[visib] > 0)
                    R = np.asarray(entry["cam_R_m2c"]).reshape(3, 3)
                    cam_pts = vertices[entry["obj_id"]] @ R.T + np.asarray(entry["cam_t_m2c"])
                    uv = cam_pts @ K.T
                    uv = uv[:, :2] / uv[:, 2:]
                    px = np.floor(uv).astype(int)  # BOP pixel (i, j) covers [i, i+1) x [j, j+1)
                    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
                    if inside.sum() < 20 or not mask.any():
                        continue
                    near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                    hit = near[px[inside, 1], px[inside, 0]].mean()
                    assert hit > 0.995, f"{scene.name}/{name} ({w}x{h}): {hit:.3f} of the points on the mask"
                    checked[(w, h)] = checked.get((w, h), 0) + 1
                    if not visib.any():  # bbox_obj is [-1] * 4 then
                        continue
                    # bbox_obj and px_count_all come from the 3x canvas of this size: all of the silhouette
                    # when it lies inside the image, else the unclipped projection (2 px: thin rims that
                    # cover no pixel centre at these sizes).
                    if info["px_count_all"] == int(mask.sum()):
                        assert info["bbox_obj"] == box_of(mask), f"{scene.name}/{name}"
                    x0, y0, bw, bh = info["bbox_obj"]
                    lo, hi = np.floor(uv.min(axis=0)), np.floor(uv.max(axis=0))
                    assert np.abs(np.array([x0, y0]) - lo).max() <= 2, f"{scene.name}/{name}"
                    assert np.abs(np.array([x0 + bw, y0 + bh]) - hi).max() <= 2, f"{scene.name}/{name}"
    assert set(checked) == set(SIZES), checked


def test_check_dataset_passes(still: Path, jittered: Path) -> None:
    from training.check_dataset import CheckConfig, check_dataset

    for root in (still, jittered):
        report = check_dataset(CheckConfig(root=root))
        assert report.sound, report.problems
        assert report.counts["images with pixels checked"] == report.counts["images"]


def test_same_seed_same_sizes_and_bytes_with_any_workers(jittered: Path, tmp_path: Path) -> None:
    again = tmp_path / "again"
    generate(_config(images=2, workers=2), again, progress=False)
    files = _data_files(jittered)
    assert files == _data_files(again) and len(files) > 20
    for rel in files:
        assert (jittered / rel).read_bytes() == (again / rel).read_bytes(), rel
    other = [scene_mode(_config().camera, SEED + 1, s) for s in range(4)]
    assert [(m.width, m.height) for m in other] != [
        (m.width, m.height) for m in (scene_mode(_config().camera, SEED, s) for s in range(4))
    ]


def test_knob_off_equals_the_base_size_alone(tmp_path: Path) -> None:
    """Off and a list of just the --camera size are the same data: the identity transform changes no bit
    (the per-image streams do not see the per-scene draw)."""
    off, base = tmp_path / "off", tmp_path / "base"
    generate(_config(images=1, sizes=()), off, progress=False)
    generate(_config(images=1, sizes=((128, 96),)), base, progress=False)
    files = _data_files(off)
    assert len(files) > 10
    for rel in [*files, Path("camera.json")]:
        assert (off / rel).read_bytes() == (base / rel).read_bytes(), rel
    assert "Image sizes vary" not in (off / "README.md").read_text()


def test_renderer_keeps_one_framebuffer_set_per_size() -> None:
    from training.synthesis.renderer import Renderer
    from training.synthesis.scene import distractor_meshes

    vertices, faces, _ = distractor_meshes()[-1]  # the unit box

    def scene(renderer: Renderer) -> tuple:
        R = np.eye(3)
        t = np.array([12.0, -5.0, 400.0])
        out = renderer.render([(1, R, t)], K, lights=[], ambient=(0.8, 0.8, 0.8))
        (sil,) = renderer.silhouettes([(1, R, t)], K, scales=[1.0])
        return out.rgb, out.depth, out.instance, sil.mask, sil.px_count_all, sil.bbox_obj

    def fresh(width: int, height: int) -> tuple:
        renderer = Renderer(width, height)
        renderer.add_mesh(1, vertices * 150.0, faces)
        try:
            return scene(renderer)
        finally:
            renderer.release()

    K = intrinsics_from_params(90.0, 90.0, 40.0, 30.0)
    renderer = Renderer(64, 48)
    renderer.add_mesh(1, vertices * 150.0, faces)
    first = scene(renderer)
    renderer.use_size(96, 40)
    wide = scene(renderer)
    renderer.use_size(64, 48)
    back = scene(renderer)
    assert renderer.sizes() == [(64, 48), (96, 40)]
    renderer.release()
    assert wide[0].shape == (40, 96, 3) and wide[3].shape == (40, 96)
    for a, b, c in zip(first, back, fresh(64, 48), strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    for a, b in zip(wide, fresh(96, 40), strict=True):
        np.testing.assert_array_equal(a, b)


def test_backgrounds_and_sensor_at_any_size(tmp_path: Path) -> None:
    from training.synthesis.backgrounds import photo_crop, procedural_background
    from training.synthesis.config import PostConfig
    from training.synthesis.sensor import SensorEffects

    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), np.random.default_rng(0).integers(0, 255, (50, 70, 3), dtype=np.uint8))
    for w, h in ((160, 90), (96, 128), (33, 17)):
        rng = np.random.default_rng(w)
        assert photo_crop(rng, [photo], w, h).shape == (h, w, 3)
        assert procedural_background(rng, w, h).shape == (h, w, 3)
        effects = SensorEffects.draw(rng, replace(PostConfig(), blur_probability=1.0, noise_std_range=(2, 3)))
        out = effects.apply(np.full((h, w, 3), 128, np.uint8), rng)
        assert out.shape == (h, w, 3) and out.dtype == np.uint8
    effects = SensorEffects(defocus_sigma=0.8, motion_length=3.0, noise_std=2.0)
    assert effects.at_scale(1.0) is effects
    doubled = effects.at_scale(2.0)
    assert (doubled.defocus_sigma, doubled.motion_length, doubled.noise_std) == (1.6, 6.0, 2.0)
