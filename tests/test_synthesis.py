"""The synthetic BOP generator: layout, annotations, geometry, determinism, symmetries, user meshes."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
trimesh = pytest.importorskip("trimesh")
pytest.importorskip("moderngl")

from model.errors import ConfigError, DatasetError  # noqa: E402
from model.rotations import axis_angle_matrix  # noqa: E402
from training.synthesis.config import preset  # noqa: E402
from training.synthesis.generate import generate  # noqa: E402
from training.synthesis.objects import (  # noqa: E402
    detect_units,
    load_mesh_folder,
    load_ycbv_objects,
)

YCB_SUBSET = "ycbv:1,2,13,16,21"


def _config(objects: str = YCB_SUBSET, seed: int = 3, images: int = 4, workers: int = 1):
    return replace(preset("ci"), objects=objects, seed=seed, images_per_scene=images, workers=workers)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    generate(_config(), root, progress=False)
    return root


def _load_json(path: Path) -> dict:
    return json.loads(path.read_text())


def _read_ply_vertices(path: Path) -> np.ndarray:
    mesh = trimesh.load(path, process=False)
    return np.asarray(mesh.vertices)


def _instances(root: Path):
    scene = root / "train_synt" / "000000"
    gt, cam, info = (
        _load_json(scene / f) for f in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json")
    )
    for im_key in gt:
        im = int(im_key)
        K = np.asarray(cam[im_key]["cam_K"]).reshape(3, 3)
        for gt_id, (entry, stats) in enumerate(zip(gt[im_key], info[im_key], strict=True)):
            name = f"{im:06d}_{gt_id:06d}.png"
            mask = cv2.imread(str(scene / "mask" / name), cv2.IMREAD_UNCHANGED)
            visib = cv2.imread(str(scene / "mask_visib" / name), cv2.IMREAD_UNCHANGED)
            yield im, K, entry, stats, mask, visib, cam[im_key]


def test_layout_and_schemas(dataset: Path) -> None:
    import jsonschema

    for name in ("camera.json", "README.md", "models/models_info.json"):
        assert (dataset / name).is_file(), name
    assert "CC BY 4.0" in (dataset / "README.md").read_text()
    info = _load_json(dataset / "models" / "models_info.json")
    assert sorted(info) == ["1", "13", "16", "2", "21"]
    model_schema = {
        "type": "object",
        "required": ["diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"],
        "properties": {
            "symmetries_discrete": {
                "type": "array",
                "items": {"type": "array", "minItems": 16, "maxItems": 16},
            },
            "symmetries_continuous": {
                "type": "array",
                "items": {"type": "object", "required": ["axis", "offset"]},
            },
        },
    }
    for obj_id, entry in info.items():
        jsonschema.validate(entry, model_schema)
        assert (dataset / "models" / f"obj_{int(obj_id):06d}.ply").is_file()
    camera = _load_json(dataset / "camera.json")
    assert {"fx", "fy", "cx", "cy", "width", "height", "depth_scale"} <= set(camera)
    scene = dataset / "train_synt" / "000000"
    gt_schema = {
        "type": "object",
        "additionalProperties": {
            "type": "array",
            "items": {
                "type": "object",
                "required": ["cam_R_m2c", "cam_t_m2c", "obj_id"],
                "properties": {
                    "cam_R_m2c": {"type": "array", "minItems": 9, "maxItems": 9},
                    "cam_t_m2c": {"type": "array", "minItems": 3, "maxItems": 3},
                    "obj_id": {"type": "integer"},
                },
            },
        },
    }
    jsonschema.validate(_load_json(scene / "scene_gt.json"), gt_schema)
    info_keys = {"bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib", "visib_fract"}
    for entries in _load_json(scene / "scene_gt_info.json").values():
        assert all(set(e) == info_keys for e in entries)
    for entry in _load_json(scene / "scene_camera.json").values():
        assert len(entry["cam_K"]) == 9 and entry["depth_scale"] == 0.1
    gt = _load_json(scene / "scene_gt.json")
    assert sorted(int(k) for k in gt) == [0, 1, 2, 3]
    for im_key, objs in gt.items():
        im = int(im_key)
        rgb = cv2.imread(str(scene / "rgb" / f"{im:06d}.jpg"))
        depth = cv2.imread(str(scene / "depth" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (96, 128, 3) and depth.shape == (96, 128) and depth.dtype == np.uint16
        assert 2 <= len(objs) <= 3 and len({o["obj_id"] for o in objs}) == len(objs)
        for gt_id in range(len(objs)):
            for folder in ("mask", "mask_visib"):
                m = cv2.imread(str(scene / folder / f"{im:06d}_{gt_id:06d}.png"), cv2.IMREAD_UNCHANGED)
                assert m.dtype == np.uint8 and set(np.unique(m)) <= {0, 255}


def test_ply_uses_bop_toolkit_types(dataset: Path) -> None:
    path = dataset / "models" / "obj_000002.ply"
    header = path.read_bytes().split(b"end_header\n")[0].decode("ascii").splitlines()
    props = [line.split() for line in header if line.startswith("property")]
    assert all(p[1] in ("float", "uchar", "list") for p in props)
    assert ["property", "list", "uchar", "int", "vertex_indices"] in props
    mesh = trimesh.load(path, process=False)
    colours = np.asarray(mesh.visual.vertex_colors)[:, :3]
    assert len(np.unique(colours, axis=0)) > 5  # painted, not one flat colour
    info = _load_json(dataset / "models" / "models_info.json")["2"]
    assert info["size_z"] == pytest.approx(213.486, abs=0.5)  # YCB-V's cracker box, in mm
    assert info["diameter"] == pytest.approx(269.573, abs=0.5)


def test_gt_info_consistent_with_masks(dataset: Path) -> None:
    from training.synthesis.writer import box_of

    seen_partial = False
    for _, _, _, stats, mask, visib, _ in _instances(dataset):
        m, v = mask > 0, visib > 0
        assert not np.any(v & ~m), "mask_visib must lie within mask"
        assert stats["px_count_visib"] == int(v.sum())
        assert stats["px_count_all"] >= int(m.sum())
        assert stats["visib_fract"] == pytest.approx(stats["px_count_visib"] / stats["px_count_all"])
        if stats["px_count_visib"] > 0:
            assert stats["bbox_visib"] == box_of(v)
            bo, bv = stats["bbox_obj"], stats["bbox_visib"]
            assert bo[0] <= bv[0] and bo[1] <= bv[1]
            assert bo[0] + bo[2] >= bv[0] + bv[2] and bo[1] + bo[3] >= bv[1] + bv[3]
        else:
            assert stats["bbox_visib"] == [-1, -1, -1, -1] == stats["bbox_obj"]
        seen_partial |= stats["visib_fract"] < 1.0
    assert seen_partial, "the ci scenes should contain some occlusion or truncation"


def test_projected_vertices_cover_mask(dataset: Path) -> None:
    vertices = {int(p.stem[4:]): _read_ply_vertices(p) for p in (dataset / "models").glob("obj_*.ply")}
    for _, K, entry, stats, mask, _, _ in _instances(dataset):
        R = np.asarray(entry["cam_R_m2c"]).reshape(3, 3)
        t = np.asarray(entry["cam_t_m2c"])
        cam = vertices[entry["obj_id"]] @ R.T + t
        uv = cam[:, :2] / cam[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        px = np.floor(uv).astype(int)  # BOP pixel (i, j) covers [i, i+1) x [j, j+1)
        h, w = mask.shape
        inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
        if inside.sum() < 20:
            continue
        # At 128x96 many vertices lie on silhouette edges, where the pixel centre may miss the triangle:
        # allow one pixel there, and demand nearly all of them on the mask itself elsewhere.
        near = cv2.dilate(mask, np.ones((3, 3), np.uint8)) > 0
        hit = near[px[inside, 1], px[inside, 0]]
        assert hit.mean() > 0.995, f"only {hit.mean():.3f} of the projected vertices fall on the mask"
        core = cv2.erode((mask > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert core.sum() == 0 or near.sum() >= core.sum()
        ys, xs = np.nonzero(mask)
        # and the mask does not extend beyond the projected model (1 px for rasterisation)
        assert xs.min() >= np.floor(uv[:, 0].min()) - 1 and xs.max() <= np.ceil(uv[:, 0].max()) + 1
        assert ys.min() >= np.floor(uv[:, 1].min()) - 1 and ys.max() <= np.ceil(uv[:, 1].max()) + 1
        bo = stats["bbox_obj"]
        if bo[0] >= 0:
            assert abs(bo[0] - np.floor(uv[:, 0].min())) <= 1 and abs(bo[1] - np.floor(uv[:, 1].min())) <= 1


def _box_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "meshes"
    folder.mkdir()
    trimesh.creation.box((0.12, 0.08, 0.05)).export(folder / "crate.stl")  # metres
    trimesh.creation.cylinder(radius=0.03, height=0.1, sections=32).export(folder / "tin.obj")
    return folder


def test_user_meshes_units_and_depth_on_surface(tmp_path: Path) -> None:
    """User meshes in metres are detected and written in mm; back-projected depth lies on the box faces."""
    folder = _box_folder(tmp_path)
    models = load_mesh_folder(folder)
    assert [m.name for m in models] == ["crate", "tin"] and [m.obj_id for m in models] == [1, 2]
    assert np.ptp(models[0].vertices, axis=0) == pytest.approx([120, 80, 50], abs=1e-4)
    config = _config(objects=str(folder), images=3)
    config = replace(
        config, scene=replace(config.scene, min_objects=2, max_objects=2, occluder_probability=0.0)
    )
    root = tmp_path / "out"
    generate(config, root, progress=False)
    info = _load_json(root / "models" / "models_info.json")
    assert info["1"]["size_x"] == pytest.approx(120.0, abs=1e-3)
    assert "symmetries_discrete" not in info["1"] and "symmetries_continuous" not in info["1"]
    checked = 0
    scene = root / "train_synt" / "000000"
    for im, K, entry, _, _, visib, camera in _instances(root):
        if entry["obj_id"] != 1 or not visib.any():
            continue
        depth = (
            cv2.imread(str(scene / "depth" / f"{im:06d}.png"), cv2.IMREAD_UNCHANGED) * camera["depth_scale"]
        )
        ys, xs = np.nonzero(visib)
        z = depth[ys, xs]
        # pixel centres at (i + 0.5, j + 0.5): BOP's convention
        pts = np.stack([(xs + 0.5 - K[0, 2]) / K[0, 0] * z, (ys + 0.5 - K[1, 2]) / K[1, 1] * z, z], axis=1)
        R = np.asarray(entry["cam_R_m2c"]).reshape(3, 3)
        local = (pts - np.asarray(entry["cam_t_m2c"])) @ R  # camera -> model
        to_surface = np.max(np.abs(local) - np.array([60.0, 40.0, 25.0]), axis=1)
        assert np.percentile(np.abs(to_surface), 99) < 0.3, "depth does not agree with the posed box"
        checked += 1
    assert checked > 0


def test_unit_detection_and_bad_folder(tmp_path: Path) -> None:
    assert detect_units([0.12, 0.3]) == "m"
    assert detect_units([12.0, 8.0]) == "cm"
    assert detect_units([120.0, 300.0]) == "mm"
    folder = _box_folder(tmp_path)
    assert np.ptp(load_mesh_folder(folder, units="mm")[0].vertices[:, 0]) == pytest.approx(0.12)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match="empty"):
        load_mesh_folder(empty)
    with pytest.raises(ConfigError, match="mesh-units"):
        load_mesh_folder(folder, units="inch")


def test_deterministic_for_a_seed_across_workers(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate(_config(objects="ycbv:2,4", images=4, workers=1), a, progress=False)
    generate(_config(objects="ycbv:2,4", images=4, workers=2), b, progress=False)
    generate(_config(objects="ycbv:2,4", images=4, seed=4), c, progress=False)
    files = sorted(p.relative_to(a) for p in (a / "train_synt").rglob("*") if p.is_file())
    assert len(files) > 10
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    gt = "train_synt/000000/scene_gt.json"
    assert (a / gt).read_bytes() != (c / gt).read_bytes()


def test_existing_output_is_not_overwritten(tmp_path: Path) -> None:
    generate(_config(objects="ycbv:2", images=1), tmp_path, progress=False)
    with pytest.raises(ConfigError, match="overwrite"):
        generate(_config(objects="ycbv:2", images=1), tmp_path, progress=False)


def test_derived_symmetries_of_ycbv() -> None:
    models = {m.obj_id: m for m in load_ycbv_objects([1, 2, 13, 14, 21])}
    can, bowl, mug, brick = models[1].symmetry, models[13].symmetry, models[14].symmetry, models[21].symmetry
    assert [c["axis"] for c in can.continuous] == [[0.0, 0.0, 1.0]]
    assert [c["axis"] for c in bowl.continuous] == [[0.0, 0.0, 1.0]] and not bowl.discrete
    assert mug.is_empty  # the handle breaks every rotation
    assert len(brick.discrete) == 1 and not brick.continuous
    assert np.allclose(brick.discrete[0][:3, :3], np.diag([-1.0, -1.0, 1.0]))
    assert models[2].symmetry.is_empty  # asymmetric objects: none, whatever the bare box allows


def _render_single(renderer, key: int, R: np.ndarray, t: np.ndarray, K: np.ndarray):
    return renderer.render([(key, R, t)], K, light_dir=(0.3, -0.4, -1.0), ambient=(0.4, 0.4, 0.4))


def test_symmetries_map_the_rendered_object_onto_itself() -> None:
    from model.rotations import random_rotation
    from training.synthesis.appearance import paint
    from training.synthesis.renderer import Renderer

    models = load_ycbv_objects([1, 2, 16, 21])
    renderer = Renderer(160, 120)
    for model in models:
        paint(model)
        renderer.add_mesh(model.obj_id, model.vertices, model.faces, model.colors)
    K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])
    rng = np.random.default_rng(0)

    def compare(key: int, T: np.ndarray, S: np.ndarray) -> tuple[float, float]:
        a = _render_single(renderer, key, T[:3, :3], T[:3, 3], K)
        TS = T @ S
        b = _render_single(renderer, key, TS[:3, :3], TS[:3, 3], K)
        ma, mb = a.instance > 0, b.instance > 0
        iou = (ma & mb).sum() / (ma | mb).sum()
        both = ma & mb
        diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean(axis=2)[both]
        return float(iou), float(np.median(diff))

    for model in models:
        transforms = model.symmetry.transforms(max_step_rad=math.pi / 3)[1:]
        for _ in range(2):
            T = np.eye(4)
            T[:3, :3] = random_rotation(rng)
            T[:3, 3] = [0, 0, 900.0]
            for S in transforms:
                iou, diff = compare(model.obj_id, T, S)
                assert iou > 0.93 and diff < 6.0, (model.name, iou, diff)
    # The cracker box's bare geometry is symmetric under 180 deg about z, but its appearance is not.
    S = np.eye(4)
    S[:3, :3] = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), math.pi)
    T = np.eye(4)
    T[:3, :3] = axis_angle_matrix(np.array([1.0, 0.0, 0.0]), 1.2)
    T[:3, 3] = [0, 0, 900.0]
    iou, diff = compare(2, T, S)
    assert iou > 0.9 and diff > 15.0, (iou, diff)


def test_renderer_depth_is_exact_on_a_plane() -> None:
    from training.synthesis.renderer import Renderer

    renderer = Renderer(64, 48)
    box = trimesh.creation.box((100.0, 80.0, 60.0))
    renderer.add_mesh(7, box.vertices, box.faces)
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    depth = renderer.render_depth(7, np.eye(3), np.array([0.0, 0.0, 1000.0]), K)
    front = depth > 0
    assert np.allclose(depth[front], 970.0, atol=1e-3)
    # the front face spans u in [32 - 5.154, 32 + 5.154]: pixels whose centre i + 0.5 is inside
    cols = np.nonzero(front[24])[0]
    assert cols.min() == 27 and cols.max() == 36
    sil = renderer.silhouettes([(7, np.eye(3), np.array([300.0, 0.0, 1000.0]))], K)[0]
    assert sil.px_count_all > sil.mask.sum() > 0  # truncated by the image border, counted on the 3x canvas
    assert sil.bbox_obj[0] + sil.bbox_obj[2] > 63


def test_cli_registers_synth() -> None:
    import tinypose

    parser = tinypose.build_parser()
    args = parser.parse_args(
        ["synth", "--out", "x", "--preset", "ci", "--objects", "ycbv:1,2", "--scenes", "2"]
    )
    from training.synthesis.command import config_from_args

    config = config_from_args(args)
    assert config.objects == "ycbv:1,2" and config.scenes == 2 and config.camera.width == 128
    with pytest.raises(ConfigError, match="camera"):
        config_from_args(parser.parse_args(["synth", "--out", "x", "--camera", "1,2,3"]))
    both = config_from_args(
        parser.parse_args(["synth", "--out", "x", "--objects-per-image", "2,4", "--model-distractors", "6"])
    )
    assert (both.scene.min_objects, both.scene.max_objects, both.scene.max_model_distractors) == (2, 4, 6)
    assert config_from_args(parser.parse_args(["synth", "--out", "x"])).scene.max_model_distractors == 3
    with pytest.raises(ConfigError, match="--model-distractors"):
        config_from_args(parser.parse_args(["synth", "--out", "x", "--model-distractors", "-1"]))
    cluttered = config_from_args(
        parser.parse_args(["synth", "--out", "x", "--behind", "0.5", "--camera-elevation", "10,45"])
    )
    assert cluttered.scene.behind_probability == 0.5 and cluttered.scene.camera_elevation_deg == (10.0, 45.0)
    default = config_from_args(parser.parse_args(["synth", "--out", "x"])).scene
    assert default.behind_probability == 0.0 and default.camera_elevation_deg == (15.0, 75.0)
    for flag, value in (("--behind", "1.5"), ("--camera-elevation", "50,20"), ("--camera-elevation", "low")):
        with pytest.raises(ConfigError, match=flag):
            config_from_args(parser.parse_args(["synth", "--out", "x", flag, value]))


def test_behind_places_an_object_beyond_another_as_the_camera_sees_it() -> None:
    """`behind_probability=1`: the second footprint lies farther from the camera than the first, near the
    same line of sight (partly hidden), and not overlapping it."""
    from training.synthesis import tabletop

    rest = tabletop.StablePoses(np.eye(4)[None], np.ones(1), np.array([40.0]))
    view = tabletop.look_at_table(azimuth=0.7, elevation=math.radians(30.0), distance_mm=900.0)
    K = np.array([[1066.0, 0.0, 320.0], [0.0, 1067.0, 240.0], [0.0, 0.0, 1.0]])
    camera = -view.R.T @ view.t
    behind = 0
    for seed in range(20):
        poses = tabletop.place_objects(np.random.default_rng(seed), [rest, rest], view, K, 640, 480,
                                       behind_probability=1.0)  # fmt: skip
        if poses[1] is None:
            continue
        front_xy, back_xy = (view.R.T @ (t - view.t) for _, t in poses)
        assert np.linalg.norm(back_xy[:2] - front_xy[:2]) >= 0.9 * 80.0  # footprints apart
        to_front = front_xy[:2] - camera[:2]
        to_back = back_xy[:2] - camera[:2]
        assert np.linalg.norm(to_back) > np.linalg.norm(to_front)
        direction, offset = to_front / np.linalg.norm(to_front), back_xy[:2] - front_xy[:2]
        sideways = abs(direction[0] * offset[1] - direction[1] * offset[0])
        assert sideways <= 0.4 * 40.0 + 1e-6  # within the front footprint's sight line
        behind += 1
    assert behind >= 10


def test_closed_outward_surfaces_are_recognised() -> None:
    from training.mesh_geometry import is_closed_outward

    box = trimesh.creation.box((100.0, 80.0, 60.0))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    assert is_closed_outward(v, f)
    assert not is_closed_outward(v, f[:, ::-1])  # wound inwards
    assert not is_closed_outward(v, f[1:])  # a hole
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    assert not is_closed_outward(v, flipped)  # one face wound the other way
    # Scans split vertices along texture seams, carry collapsed faces and two-sided fins: still closed.
    seams = np.vstack([v, v])
    split = f.copy()
    split[::2] += len(v)
    extra = np.array([[0, 0, 3], [1, 2, 5], [2, 1, 5]])
    assert is_closed_outward(seams, np.vstack([split, extra]))


def test_skipping_back_faces_leaves_the_image_unchanged() -> None:
    from model.rotations import random_rotation
    from training.synthesis.renderer import Renderer

    box = trimesh.creation.box((100.0, 80.0, 60.0))
    torus = trimesh.creation.torus(major_radius=60.0, minor_radius=20.0)
    renderer = Renderer(96, 72)
    for key, mesh in ((1, box), (2, torus)):
        renderer.add_mesh(key, mesh.vertices, mesh.faces)  # closed: back faces skipped
        renderer.add_mesh(key + 10, mesh.vertices, mesh.faces, cull_back_faces=False)
    renderer.add_mesh(3, box.vertices, box.faces[:, ::-1])  # wound inwards: every face drawn
    assert renderer.culls_back_faces(1) and renderer.culls_back_faces(2)
    assert not renderer.culls_back_faces(11) and not renderer.culls_back_faces(3)
    K = np.array([[120.0, 0, 48], [0, 120.0, 36], [0, 0, 1]])
    rng = np.random.default_rng(0)
    for _ in range(6):
        poses = [
            (random_rotation(rng), np.array([*rng.uniform(-40, 40, 2), rng.uniform(350, 600)])) for _ in "ab"
        ]
        culled = renderer.render([(1, *poses[0]), (2, *poses[1])], K)
        full = renderer.render([(11, *poses[0]), (12, *poses[1])], K)
        np.testing.assert_array_equal(culled.rgb, full.rgb)
        np.testing.assert_array_equal(culled.depth, full.depth)
        np.testing.assert_array_equal(culled.instance, full.instance)
        for a, b in zip(
            renderer.silhouettes([(1, *poses[0]), (2, *poses[1])], K),
            renderer.silhouettes([(11, *poses[0]), (12, *poses[1])], K),
            strict=True,
        ):
            np.testing.assert_array_equal(a.mask, b.mask)
            assert (a.px_count_all, a.bbox_obj) == (b.px_count_all, b.bbox_obj)
        inward = renderer.render([(3, *poses[0])], K)  # inside faces shaded, outline the same
        np.testing.assert_array_equal(inward.instance > 0, renderer.render([(11, *poses[0])], K).instance > 0)


def test_fast_png_settings_are_lossless() -> None:
    from training.synthesis import writer

    rng = np.random.default_rng(1)
    mask = np.zeros((48, 64), np.uint8)
    mask[10:30, 5:40] = 255
    depth = (rng.uniform(5000, 9000) + np.cumsum(rng.integers(-3, 4, (48, 64)), axis=1)).astype(np.uint16)
    for kind, image in (("mask", mask), ("depth", depth)):
        ok, data = cv2.imencode(".png", image, writer.png_params(kind))
        assert ok
        decoded = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        assert decoded.dtype == image.dtype
        np.testing.assert_array_equal(decoded, image)
    with pytest.raises(ValueError, match="kind"):
        writer.png_params("rgb")


def test_sensor_noise_follows_its_formula() -> None:
    """The sensor's lookup tables give, to the bit, the per-pixel formula: tone curve, then
    noise_std * sqrt(0.25 + level / 255) times a standard normal draw."""
    from training.synthesis.sensor import SensorEffects

    effects = SensorEffects(gains=(1.2, 0.9, 1.0), gamma=1.1, noise_std=3.0)
    image = np.random.default_rng(2).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    out = effects.apply(image, np.random.default_rng(7))
    levels = np.arange(256, dtype=np.float32) / 255.0
    toned = np.empty_like(image)
    for c in range(3):
        lut = np.clip((levels**2.2 * effects.gains[c]) ** (1.0 / (2.2 * effects.gamma)), 0.0, 1.0)
        toned[:, :, c] = np.round(lut * 255.0).astype(np.uint8)[image[:, :, c]]
    signal = toned.astype(np.float32)
    std = effects.noise_std * np.sqrt(0.25 + signal / 255.0)
    noisy = signal + np.random.default_rng(7).standard_normal(image.shape, dtype=np.float32) * std
    np.testing.assert_array_equal(out, np.clip(noisy + 0.5, 0, 255).astype(np.uint8))


def test_model_geometry_follows_its_arrays() -> None:
    """Diameter and closedness are computed once per mesh, and again when the arrays are replaced."""
    from training.synthesis.objects import ObjectModel

    box = trimesh.creation.box((120.0, 80.0, 50.0))
    model = ObjectModel(1, "crate", np.asarray(box.vertices), np.asarray(box.faces))
    assert model.diameter == pytest.approx(math.sqrt(120.0**2 + 80.0**2 + 50.0**2))
    assert model.closed_outward
    model.vertices = model.vertices * 2.0
    assert model.diameter == pytest.approx(2.0 * math.sqrt(120.0**2 + 80.0**2 + 50.0**2))
    model.faces = model.faces[:, ::-1]
    assert not model.closed_outward
