"""A real YCB-V test frame (BOP layout, 6D ground truth) against the textured models and the renderer.

The render of the frame's ground truth with the YCB textured scans must sit on the photograph: each object's
rendered silhouette box within 2 px of BOP's `bbox_obj`, and the grey levels inside the rendered masks
correlated with the photo's, more than when the photo is shifted by a few pixels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("moderngl")

FRAME_OBJECTS = {2, 4, 5, 10, 15}  # cracker box, tomato soup can, mustard bottle, banana, power drill
TEXTURED = (2, 5, 15)  # printed or two-coloured surfaces with grey-level structure; the banana is uniform


@pytest.fixture(scope="module")
def real_frame(real_ycbv_split: Path, ycb_textured_models: Path, tmp_path_factory: pytest.TempPathFactory):
    from training.bop import BopDataset
    from training.dataset_renders import GroundTruthRenderer, write_render_view
    from training.synthesis.model_folders import bop_models_folder, load_bop_models

    out = tmp_path_factory.mktemp("renders")
    with bop_models_folder(ycb_textured_models, only=FRAME_OBJECTS) as models_dir:
        dataset = BopDataset(real_ycbv_split, str(models_dir))
        (record,) = dataset.records("test", min_visib_fract=-1.0)
        renderer = GroundTruthRenderer(load_bop_models(models_dir))
        path, agreements = write_render_view(record, renderer, out)
        render = renderer.render(record)
    return record, render, path, {a.obj_id: a for a in agreements}


def test_render_of_the_ground_truth_lies_on_the_real_photo(real_frame) -> None:
    import cv2

    from training.dataset_renders import render_agreement

    record, render, path, agreements = real_frame
    assert set(agreements) == FRAME_OBJECTS
    for obj_id, agreement in agreements.items():
        assert agreement.bbox_offset_px <= 2.0, (obj_id, agreement)
    for obj_id in TEXTURED:
        assert agreements[obj_id].ncc >= 0.3, (obj_id, agreements[obj_id])
    photo = cv2.imread(str(record.rgb_path), cv2.IMREAD_COLOR)[:, :, ::-1]
    shifted = {a.obj_id: a.ncc for a in render_agreement(record, np.roll(photo, 12, axis=1), render)}
    aligned = np.mean([agreements[i].ncc for i in TEXTURED])
    assert aligned - np.mean([shifted[i] for i in TEXTURED]) > 0.1
    view = cv2.imread(str(path))
    assert view.shape == (record.height, 3 * record.width, 3)  # photo | render | blend


ONNX = Path(__file__).resolve().parents[1] / "model" / "weights" / "tinydetr_pose_synth_ycbv.onnx"
PINNED = ONNX.parent / "metrics.json"
# The floor under every bundle, kept here rather than in the bundle's own metrics.json so that re-pinning a
# weaker model does not lower it: the objects the served answer has found on this frame, each with ADD-S
# within 20 % of its diameter (the soup can, 13 % visible behind the mustard bottle, is not yet among them).
FOUND_WITHIN_FIFTH_OF_DIAMETER = {2, 5, 15}  # cracker box, mustard bottle, power drill


@pytest.mark.slow
def test_bundled_model_on_the_real_frame_keeps_what_was_measured(real_ycbv_split, ycb_textured_models):
    """The service's default answer on the real frame: each object found (IoU >= 0.5 at the served
    threshold) stays found, and no object's IoU or ADD-S (as a fraction of its diameter) gets worse than
    pinned in metrics.json by more than 0.05; whatever metrics.json pins, the floor above holds."""
    import json

    from training.evaluation.heldout import real_frame_report

    pin = json.loads(PINNED.read_text())["real_ycbv_scene50"]
    measured = {
        o["obj_id"]: o for o in real_frame_report(ONNX, real_ycbv_split, ycb_textured_models)["objects"]
    }
    assert sorted(measured) == sorted(o["obj_id"] for o in pin["objects"])
    for expected in pin["objects"]:
        got = measured[expected["obj_id"]]
        assert got["found"] or not expected["found"], (expected, got)
        assert got["iou"] >= expected["iou"] - 0.05, (expected, got)
        if expected["adds_over_diameter"] is not None:
            assert got["adds_over_diameter"] is not None, (expected, got)
            assert got["adds_over_diameter"] <= expected["adds_over_diameter"] + 0.05, (expected, got)
    for obj_id in FOUND_WITHIN_FIFTH_OF_DIAMETER:
        got = measured[obj_id]
        assert got["found"] and got["adds_over_diameter"] <= 0.2, got
