"""Every case of the official bop_toolkit / YCB-Video reference vectors, reproduced within 1e-6."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from training.metrics import bop19, pose_errors
from training.metrics.auc import vocap_auc
from training.metrics.symmetry import symmetry_transformations

# Official bop_toolkit outputs (commit in the file's "meta"), vendored so the test can never skip.
VECTORS_PATH = Path(__file__).resolve().parent / "data" / "metric_vectors.json"
TOLERANCE = 1e-6


def _decode(value):
    """The file writes non-finite numbers as the strings 'inf' / 'nan'."""
    if isinstance(value, str):
        return float(value)
    if isinstance(value, list):
        return [_decode(v) for v in value]
    return value


def _close(actual: float, expected: float, tolerance: float = TOLERANCE) -> bool:
    if math.isnan(expected):
        return math.isnan(actual)
    if math.isinf(expected):
        return actual == expected
    return abs(actual - expected) <= tolerance * max(1.0, abs(expected))


@pytest.fixture(scope="module")
def vectors() -> dict:
    return json.loads(VECTORS_PATH.read_text())


def _vectors() -> dict:
    return json.loads(VECTORS_PATH.read_text()) if VECTORS_PATH.exists() else {}


def _cases(section: str) -> list:
    data = _vectors()
    if not data:
        return []
    return data[section] if section != "vsd_from_depth" else data[section]["cases"]


@pytest.mark.parametrize(
    "case", _cases("symmetry_transformations"), ids=lambda c: f"{c['object']}-{c['max_sym_disc_step']}"
)
def test_symmetry_transformations(case: dict) -> None:
    syms = symmetry_transformations(case["models_info"], case["max_sym_disc_step"])
    assert len(syms) == case["count"]
    for sample in case["samples"]:
        ours = syms[sample["index"]]
        np.testing.assert_allclose(ours["R"], sample["R"], atol=TOLERANCE)
        np.testing.assert_allclose(ours["t"][:, 0], sample["t"], atol=TOLERANCE)
    if isinstance(case["all"], list):
        assert len(case["all"]) == len(syms)
        for ours, theirs in zip(syms, case["all"], strict=True):
            np.testing.assert_allclose(ours["R"], theirs["R"], atol=TOLERANCE)
            np.testing.assert_allclose(ours["t"][:, 0], theirs["t"], atol=TOLERANCE)
    for sym in syms:
        assert sym["R"].shape == (3, 3) and sym["t"].shape == (3, 1)


@pytest.mark.parametrize("case", _cases("pose_errors"), ids=lambda c: f"{c['object']}-{c['case']}")
def test_pose_errors(case: dict, vectors: dict) -> None:
    obj = vectors["objects"][case["object"]]
    points = np.asarray(obj["pts"], dtype=np.float64)
    diameter = obj["diameter"]
    syms = symmetry_transformations(obj["models_info"], vectors["meta"]["max_sym_disc_step"])
    K = np.asarray(vectors["meta"]["K_ycbv_uw"])
    R_gt, R_est = np.asarray(case["R_gt"]), np.asarray(case["R_est"])
    t_gt, t_est = np.asarray(case["t_gt"]).reshape(3, 1), np.asarray(case["t_est"]).reshape(3, 1)
    expected = {k: _decode(v) for k, v in case["errors"].items()}

    ours = {
        "add": pose_errors.add(R_est, t_est, R_gt, t_gt, points),
        "adi": pose_errors.adi(R_est, t_est, R_gt, t_gt, points),
        "mssd": pose_errors.mssd(R_est, t_est, R_gt, t_gt, points, syms),
        "mspd": pose_errors.mspd(R_est, t_est, R_gt, t_gt, K, points, syms),
        "re": pose_errors.re(R_est, R_gt),
        "te": pose_errors.te(t_est, t_gt),
        "proj": pose_errors.proj(R_est, t_est, R_gt, t_gt, K, points),
    }
    for name, value in expected.items():
        # acos is ill-conditioned at 0 and 180 degrees: inv(R) vs R^T differ by ~2e-6 deg there.
        tolerance = 1e-5 if name == "re" else TOLERANCE
        assert _close(ours[name], value, tolerance), (name, ours[name], value)

    assert pose_errors.spheres_overlap(t_est, t_gt, diameter) == case["spheres_overlap"]
    mssd_gated, mspd_value, _ = bop19.estimate_errors(
        R_est, t_est, R_gt, t_gt, points, syms, diameter, K, None, None
    )
    written = {k: _decode(v) for k, v in case["errors_as_written_by_eval_calc_errors"].items()}
    assert _close(mssd_gated, written["mssd"])
    gated_add = ours["add"] if case["spheres_overlap"] else math.inf
    gated_adi = ours["adi"] if case["spheres_overlap"] else math.inf
    assert _close(gated_add, written["add"]) and _close(gated_adi, written["adi"])

    normalized = {k: _decode(v) for k, v in case["normalized"].items()}
    assert _close(mssd_gated / diameter, normalized["mssd_over_diameter"])
    assert _close(
        mspd_value * 640.0 / vectors["meta"]["image_size_wh"][0], normalized["mspd_times_640_over_w"]
    )
    assert _close(gated_add / diameter, normalized["add_over_diameter"])
    assert _close(gated_adi / diameter, normalized["adi_over_diameter"])
    assert [mssd_gated / diameter < th for th in bop19.MSSD_THRESHOLDS] == case["correct_mssd_at_th"]
    assert [mspd_value < th for th in bop19.MSPD_THRESHOLDS] == case["correct_mspd_at_th"]
    assert (gated_add / diameter < 0.1) == case["correct_add_0.1d"]
    assert (gated_adi / diameter < 0.1) == case["correct_adi_0.1d"]


def test_thresholds_equal_bop_toolkit(vectors: dict) -> None:
    thresholds = vectors["meta"]["bop19_thresholds"]
    assert list(bop19.VSD_TAUS) == thresholds["vsd_taus_x_diam"]
    assert list(bop19.VSD_THRESHOLDS) == thresholds["vsd_correct_th"]
    assert list(bop19.MSSD_THRESHOLDS) == thresholds["mssd_th_x_diam"]
    assert list(bop19.MSPD_THRESHOLDS) == thresholds["mspd_th_px_x_w_over_640"]
    assert thresholds["vsd_delta_mm"] == bop19.VSD_DELTA_MM


@pytest.mark.parametrize("case", _cases("vsd_from_depth"), ids=lambda c: c["case"])
def test_vsd_from_depth(case: dict) -> None:
    rendered = {"gt": np.asarray(case["depth_gt_rendered"]), "est": np.asarray(case["depth_est_rendered"])}
    R_gt, t_gt = np.eye(3), np.array([0.0, 0.0, 1.0])
    R_est, t_est = np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 2.0])

    def render_depth(R: np.ndarray, t: np.ndarray) -> np.ndarray:
        return rendered["gt"] if np.allclose(R, R_gt) and np.allclose(t.ravel(), t_gt) else rendered["est"]

    ours = pose_errors.vsd(
        R_est, t_est, R_gt, t_gt, np.asarray(case["depth_test"]), np.asarray(case["K"]), case["delta"],
        case["taus"], case["normalized_by_diameter"], case["diameter"], render_depth, case["cost_type"],
    )  # fmt: skip
    np.testing.assert_allclose(ours, case["vsd_per_tau"], atol=TOLERANCE, rtol=0)


@pytest.mark.parametrize(
    "case", _cases("vocap_auc") and _vectors()["vocap_auc"]["cases"], ids=lambda c: c["case"]
)
def test_vocap_auc(case: dict) -> None:
    assert _close(vocap_auc(_decode(case["dists_m"])), _decode(case["vocap_auc"]))


def test_vocap_per_object_mean_and_pooled(vectors: dict) -> None:
    example = vectors["vocap_auc"]["per_object_example"]
    per_object = {obj: vocap_auc(_decode(d)) for obj, d in example["dists_m_by_obj"].items()}
    for obj, value in example["auc_by_obj"].items():
        assert _close(per_object[obj], value)
    assert _close(float(np.mean(list(per_object.values()))), example["mean_over_objects"])
    pooled = [d for dists in example["dists_m_by_obj"].values() for d in _decode(dists)]
    assert _close(vocap_auc(pooled), example["pooled_all_instances_like_matlab_All_21_objects"])


def test_vocap_undefined_value_is_configurable() -> None:
    assert vocap_auc([0.2, math.inf], undefined=0.0) == 0.0
    assert math.isnan(vocap_auc([]))


def test_bop19_ar_example(vectors: dict) -> None:
    example = vectors["bop19_ar_example"]
    scene_id = 48
    targets = [bop19.Target(**t) for t in example["targets"]]
    gts = {
        (scene_id, int(im_id)): [
            bop19.GtInstance(obj_id=gt["obj_id"], visib_fract=info["visib_fract"])
            for gt, info in zip(gt_list, example["scene_gt_info"][im_id], strict=True)
        ]
        for im_id, gt_list in example["scene_gt"].items()
    }
    estimates = [dict(est, scene_id=scene_id) for est in example["estimates"]]
    kept = bop19.select_top_estimates(estimates, targets)
    assert sorted(est["est_id"] for est in kept) == example["kept_est_ids_after_ntop"]

    inst_counts: dict = {}
    for t in targets:
        inst_counts.setdefault((t.scene_id, t.im_id), {})[t.obj_id] = t.inst_count
    for im_id, expected in example["valid_gt"].items():
        key = (scene_id, int(im_id))
        assert bop19.valid_gt_mask(gts[key], inst_counts[key]) == expected

    errors = [
        bop19.EstimateErrors(
            scene_id=scene_id,
            im_id=est["im_id"],
            obj_id=est["obj_id"],
            score=est["score"],
            est_id=est["est_id"],
            mssd={int(k): v for k, v in est["mssd_mm"].items()},
            mspd={int(k): v for k, v in est["mspd_px"].items()},
            vsd={int(k): v for k, v in est["vsd_per_tau"].items()},
        )  # fmt: skip
        for est in kept
    ]
    diameters = {int(k): v for k, v in example["diameters"].items()}
    scores = bop19.average_recall(gts, targets, errors, diameters)
    np.testing.assert_allclose(scores.recall_mssd, example["recall_mssd_per_th"], atol=TOLERANCE, rtol=0)
    np.testing.assert_allclose(scores.recall_mspd, example["recall_mspd_per_th"], atol=TOLERANCE, rtol=0)
    np.testing.assert_allclose(
        scores.recall_vsd, example["recall_vsd_per_tau_per_th"], atol=TOLERANCE, rtol=0
    )
    assert _close(scores.ar_mssd, example["AR_MSSD"])
    assert _close(scores.ar_mspd, example["AR_MSPD"])
    assert _close(scores.ar_vsd, example["AR_VSD"])
    assert _close(scores.ar, example["AR"])


def test_bop19_matching_is_greedy_by_score_and_strict() -> None:
    # The higher-scored estimate takes GT 0 even though the other one is closer to it.
    candidates = [(0.5, 10, {0: 0.01, 1: 0.5}), (0.9, 11, {0: 0.2, 1: 0.3})]
    assert bop19.match_poses(candidates, 0.4, [True, True]) == {0: 11}
    # strictly below the threshold; invalid GTs are never matched.
    assert bop19.match_poses([(1.0, 0, {0: 0.4})], 0.4, [True]) == {}
    assert bop19.match_poses([(1.0, 0, {0: 0.1})], 0.4, [False]) == {}


def test_sphere_projections_overlap_gate() -> None:
    # Radius 50 mm at 1 m: the silhouettes have radius 0.05 in normalised image units each.
    assert pose_errors.sphere_projections_overlap([0.0, 0.0, 1000.0], [99.0, 0.0, 1000.0], 50.0)
    assert not pose_errors.sphere_projections_overlap([0.0, 0.0, 1000.0], [100.0, 0.0, 1000.0], 50.0)
    assert not pose_errors.sphere_projections_overlap([0.0, 0.0, 0.0], [0.0, 0.0, 1000.0], 50.0)
