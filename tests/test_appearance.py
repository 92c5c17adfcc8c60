"""Each appearance path of the synthetic data: UV textures, per-vertex colours, procedural colours.

The meshes and textures are made here (a cube whose six faces map to six cells of a colour atlas, a PLY box
with vertex colours), rendered with a known pose and flat light, read back and compared with the colours
they carry; then written as a BOP dataset and read again.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("moderngl")
trimesh = pytest.importorskip("trimesh")

# Atlas of 3 x 2 cells, 64 px each; cell k holds FACE_COLOURS[k] (RGB).
FACE_COLOURS = [(220, 30, 30), (30, 200, 40), (40, 60, 230), (240, 220, 20), (200, 40, 210), (20, 210, 210)]
CELL = 64
# Each face: outward normal axis, sign, and two in-plane axes (u, v) seen from outside.
FACES = [(2, 1, 0, 1), (2, -1, 0, 1), (0, 1, 2, 1), (0, -1, 2, 1), (1, 1, 0, 2), (1, -1, 0, 2)]
FLAT = {"lights": [], "ambient": (1.0, 1.0, 1.0), "specular": 0.0}


def atlas() -> np.ndarray:
    image = np.zeros((2 * CELL, 3 * CELL, 3), np.uint8)
    for k, colour in enumerate(FACE_COLOURS):
        row, col = divmod(k, 3)
        image[row * CELL : (row + 1) * CELL, col * CELL : (col + 1) * CELL] = colour
    return image


def write_textured_cube(folder: Path, side_m: float = 0.1) -> Path:
    """folder/textured.obj + textured.mtl + atlas.png: a cube (metres) whose faces map to the atlas cells."""
    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / "atlas.png"), atlas()[:, :, ::-1])
    (folder / "textured.mtl").write_text("newmtl cube\nKd 1 1 1\nmap_Kd atlas.png\n")
    lines, v_count = ["mtllib textured.mtl", "usemtl cube"], 0
    for k, (axis, sign, ua, va) in enumerate(FACES):
        row, col = divmod(k, 3)
        for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            p = np.zeros(3)
            p[axis] = sign * side_m / 2
            p[ua], p[va] = du * side_m / 2, dv * side_m / 2
            lines.append("v {:.6f} {:.6f} {:.6f}".format(*p))
            # uv origin bottom-left; cell (row, col) of the image counted from the top.
            u = (col + 0.5 + 0.4 * du) / 3.0
            v = 1.0 - (row + 0.5 - 0.4 * dv) / 2.0
            lines.append(f"vt {u:.6f} {v:.6f}")
        a = v_count + 1
        lines += [f"f {a}/{a} {a + 1}/{a + 1} {a + 2}/{a + 2}", f"f {a}/{a} {a + 2}/{a + 2} {a + 3}/{a + 3}"]
        v_count += 4
    (folder / "textured.obj").write_text("\n".join(lines) + "\n")
    return folder / "textured.obj"


def render_face(model, R: np.ndarray) -> np.ndarray:
    """The model rendered 400 mm in front of a 96 x 96 camera with flat light; returns RGB."""
    from training.synthesis.renderer import Renderer

    renderer = Renderer(96, 96)
    renderer.add_mesh(1, model.vertices, model.faces, model.colors, model.normals, model.uv, model.texture)
    K = np.array([[200.0, 0.0, 48.0], [0.0, 200.0, 48.0], [0.0, 0.0, 1.0]])
    return renderer.render([(1, R, np.array([0.0, 0.0, 400.0]))], K, **FLAT).rgb


def test_uv_texture_of_a_scan_folder_is_rendered(tmp_path: Path) -> None:
    from training.synthesis.model_folders import load_model_folder

    write_textured_cube(tmp_path / "models" / "cube")
    (model,) = load_model_folder(tmp_path / "models")
    assert model.appearance == "texture" and model.uv is not None
    assert np.ptp(model.vertices, axis=0) == pytest.approx([100.0] * 3)  # metres -> mm, box-centred
    # Looking at the +z face: camera x = model x, camera y = -model y, camera z = -model z.
    front = render_face(model, np.diag([1.0, -1.0, -1.0]))
    centre = front[40:56, 40:56].reshape(-1, 3).astype(int)
    assert np.abs(centre - FACE_COLOURS[0]).max() <= 2, centre.mean(axis=0)
    # The +x face (cell 2, blue) after turning the cube by 90 degrees about y.
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    side = render_face(model, np.diag([1.0, -1.0, -1.0]) @ turn.T)
    assert np.abs(side[40:56, 40:56].reshape(-1, 3).astype(int) - FACE_COLOURS[2]).max() <= 2


def test_vertex_colours_of_a_ply_are_rendered(tmp_path: Path) -> None:
    from training.synthesis.model_folders import load_model_folder

    box = trimesh.creation.box((80.0, 80.0, 80.0))
    box = box.subdivide()
    colours = np.tile(np.array([[30, 90, 200, 255]], np.uint8), (len(box.vertices), 1))
    colours[box.vertices[:, 2] < 0] = (250, 120, 10, 255)  # the back half orange
    box.visual = trimesh.visual.ColorVisuals(box, vertex_colors=colours)
    folder = tmp_path / "meshes"
    folder.mkdir()
    box.export(folder / "obj_000007.ply")
    (model,) = load_model_folder(folder, units="mm")
    assert model.obj_id == 7 and model.appearance == "vertex"
    front = render_face(model, np.diag([1.0, -1.0, -1.0]))  # sees the +z half: blue
    assert np.abs(front[44:52, 44:52].reshape(-1, 3).astype(int) - (30, 90, 200)).max() <= 2
    back = render_face(model, np.eye(3))  # sees the -z half: orange
    assert np.abs(back[44:52, 44:52].reshape(-1, 3).astype(int) - (250, 120, 10)).max() <= 2


def test_procedural_appearance_replaces_a_texture_when_asked(tmp_path: Path) -> None:
    from training.synthesis.config import preset
    from training.synthesis.generate import load_objects

    write_textured_cube(tmp_path / "models" / "cube")
    config = replace(preset("ci"), models_dir=str(tmp_path / "models"))
    assert load_objects(config).objects[0].appearance == "texture"
    (painted,) = load_objects(replace(config, appearance="procedural")).objects
    assert painted.texture is None and painted.appearance == "vertex"
    assert len(np.unique(painted.colors, axis=0)) > 3  # a pattern, not one colour


def test_textured_synthetic_dataset_is_bop_and_passes_the_doctor(tmp_path: Path) -> None:
    import tinypose
    from training.check_dataset import CheckConfig, check_dataset
    from training.synthesis.model_folders import load_bop_models

    write_textured_cube(tmp_path / "models" / "cube")
    out = tmp_path / "data"
    code = tinypose.main(["synth", "--out", str(out), "--models", str(tmp_path / "models"), "--preset", "ci",
                          "--scenes", "1", "--images-per-scene", "6", "--no-progress"])  # fmt: skip
    assert code == 0
    header = (out / "models" / "obj_000001.ply").read_bytes()[:600].decode("ascii", "replace")
    assert "comment TextureFile obj_000001.png" in header and "property float texture_u" in header
    (model,) = load_bop_models(out / "models")
    assert model.appearance == "texture"
    np.testing.assert_array_equal(model.texture, atlas())
    front = render_face(model, np.diag([1.0, -1.0, -1.0]))
    assert np.abs(front[40:56, 40:56].reshape(-1, 3).astype(int) - FACE_COLOURS[0]).max() <= 2
    report = check_dataset(CheckConfig(root=out, renders_dir=tmp_path / "renders", num_overlays=2))
    assert report.sound, report.problems
    assert len(report.renders) == 2 and len(list((tmp_path / "renders").glob("*.png"))) == 2
