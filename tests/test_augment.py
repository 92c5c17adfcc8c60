"""Augmentation keeps the pinhole model exact: projected model points stay on the transformed masks."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from model import camera
from model.config import ModelConfig
from tests.bop_fixtures import make_bop_dataset
from training.augment import (
    AugmentConfig,
    GeometricConfig,
    PhotometricConfig,
    apply_photometric,
    prepare_view,
    sample_geometric,
    warp_mask,
)
from training.bop import BopDataset
from training.data import PoseDataset, read_mask, read_rgb

INPUT_HW = (128, 192)
STRONG = AugmentConfig(geometric=GeometricConfig(p=1.0, scale=(0.6, 1.8), max_shift=0.25))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> BopDataset:
    root = tmp_path_factory.mktemp("bop_aug")
    make_bop_dataset(root, scene_ids=(0,), images_per_scene=4, objects_per_image=2, separated=True, seed=3)
    return BopDataset(root)


def _projection_agreement(dataset: BopDataset, use_new_K: bool, draws: int = 12) -> tuple[list, list, list]:
    """For unoccluded objects fully inside the augmented view: fraction of projected points inside the
    warped mask, the same within one pixel of it, and the distance between the mask centroid and the
    projected-points centroid (source pixels)."""
    models = dataset.models()
    inside_fractions, near_fractions, centroid_errors = [], [], []
    for record in dataset.records("train"):
        image = read_rgb(record.rgb_path)
        for draw in range(draws):
            rng = np.random.default_rng([7, record.im_id, draw])
            view = prepare_view(image, record.K, INPUT_HW, STRONG, rng)
            K = view.K if use_new_K else record.K
            for inst in record.instances:
                if inst.visib_fract < 1.0:
                    continue
                mask = warp_mask(read_mask(inst.mask_visib_path), view.transform, INPUT_HW)
                ys, xs = np.nonzero(mask)
                uv = camera.project(models[inst.obj_id].points_m @ inst.R.T + inst.t_m, K)
                in_image = (
                    (uv[:, 0] >= 0) & (uv[:, 0] < INPUT_HW[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < INPUT_HW[0])
                )
                if not in_image.all() or len(xs) < 30:
                    continue  # cut by the crop: its mask is no longer the whole silhouette
                cols, rows = uv[:, 0].astype(int), uv[:, 1].astype(int)
                inside_fractions.append(mask[rows, cols].mean())
                near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                near_fractions.append(near[rows, cols].mean())
                mask_centroid = np.array([xs.mean() + 0.5, ys.mean() + 0.5])
                centroid_errors.append(np.linalg.norm(mask_centroid - uv.mean(axis=0)) / view.transform[0, 0])
    return inside_fractions, near_fractions, centroid_errors


def test_projected_points_fall_on_the_transformed_mask(dataset: BopDataset) -> None:
    inside, near, centroid = _projection_agreement(dataset, use_new_K=True)
    assert len(inside) >= 40  # enough random draws kept the objects in view
    # Points on the silhouette's edge land on either side of the boundary pixels, and nearest-neighbour
    # resampling moves the boundary by up to half a source pixel; at 15-40 px object sizes that costs a few
    # percent, so the strict count is checked on average and the one-pixel-tolerant count on every draw.
    assert np.mean(inside) >= 0.95 and min(inside) >= 0.9
    assert min(near) >= 0.99
    # surface samples are not the silhouette's area centroid, so allow a few pixels (source scale)
    assert max(centroid) < 3.0


def test_the_check_fails_when_K_is_not_transformed(dataset: BopDataset) -> None:
    inside, near, _ = _projection_agreement(dataset, use_new_K=False, draws=4)
    assert inside and np.mean(inside) < 0.7 and np.mean(near) < 0.8


def test_no_augmentation_is_exactly_the_letterbox(dataset: BopDataset) -> None:
    record = dataset.records("train")[0]
    image = read_rgb(record.rgb_path)
    view = prepare_view(image, record.K, INPUT_HW, None, np.random.default_rng(0))
    boxed = camera.letterbox(image, record.K, INPUT_HW)
    np.testing.assert_array_equal(view.image, boxed.image)
    np.testing.assert_allclose(view.K, boxed.intrinsics)
    off = prepare_view(image, record.K, INPUT_HW, AugmentConfig(enabled=False), np.random.default_rng(0))
    np.testing.assert_array_equal(off.image, boxed.image)


def test_geometric_transforms_are_axis_aligned_zoom_and_shift_without_flip() -> None:
    rng = np.random.default_rng(0)
    config = GeometricConfig(p=1.0, scale=(0.5, 2.0), max_shift=0.2)
    scales = []
    for _ in range(200):
        A = sample_geometric(rng, (120, 160), config)
        assert A[0, 1] == 0 and A[1, 0] == 0 and np.allclose(A[2], [0, 0, 1])
        assert A[0, 0] > 0 and A[0, 0] == A[1, 1]  # same zoom on both axes, never mirrored
        scales.append(A[0, 0])
        centre = camera.transform_points(np.array([80.0, 60.0]), A)
        assert abs(centre[0] - 80) <= 0.2 * 160 + 1e-9 and abs(centre[1] - 60) <= 0.2 * 120 + 1e-9
    assert 0.5 <= min(scales) < 0.7 and 1.5 < max(scales) <= 2.0
    np.testing.assert_array_equal(sample_geometric(rng, (120, 160), GeometricConfig(p=0.0)), np.eye(3))


def test_photometric_changes_pixels_only_and_is_reproducible() -> None:
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    always = PhotometricConfig(p_color=1.0, p_blur=1.0, p_noise=1.0, p_jpeg=1.0)
    out = apply_photometric(image, np.random.default_rng(5), always)
    assert out.shape == image.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - image).mean() > 2
    np.testing.assert_array_equal(out, apply_photometric(image, np.random.default_rng(5), always))
    never = PhotometricConfig(p_color=0.0, p_blur=0.0, p_noise=0.0, p_jpeg=0.0)
    np.testing.assert_array_equal(apply_photometric(image, np.random.default_rng(5), never), image)


def test_dataset_boxes_are_the_visible_boxes_after_cropping(dataset: BopDataset) -> None:
    """Strong zoom-in crops cut objects: each kept box is the box of the warped visible mask, and
    instances that leave the image are dropped."""
    crop = AugmentConfig(geometric=GeometricConfig(p=1.0, scale=(1.8, 2.5), max_shift=0.3))
    config = ModelConfig(input_height=INPUT_HW[0], input_width=INPUT_HW[1])
    records = dataset.records("train")
    data = PoseDataset(records, dataset.models(), config, augment=crop, seed=11)
    dropped = 0
    for epoch in range(3):
        data.set_epoch(epoch)
        for index, record in enumerate(records):
            _, K, target, meta = data[index]
            A = meta["transform"].double().numpy()
            np.testing.assert_allclose(K.numpy(), camera.transform_intrinsics(record.K, A), rtol=1e-5)
            dropped += len(record.instances) - len(meta["gt_ids"])
            by_gt = {inst.gt_id: inst for inst in record.instances}
            for box, gt_id in zip(target["boxes"].numpy(), meta["gt_ids"], strict=True):
                mask = warp_mask(read_mask(by_gt[gt_id].mask_visib_path), A, INPUT_HW)
                ys, xs = np.nonzero(mask)
                expected = np.array([(xs.min() + xs.max() + 1) / 2, (ys.min() + ys.max() + 1) / 2])
                size = np.array([xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()])
                scale = np.array(INPUT_HW[::-1], dtype=float)
                # boxes not cut by the crop come from the transformed bbox_visib: within a pixel of the mask's
                np.testing.assert_allclose(box[:2] * scale, expected, atol=1.0)
                np.testing.assert_allclose(box[2:] * scale, size, atol=2.0 * A[0, 0])
    assert dropped > 0


def test_dataset_draws_are_reproducible_and_change_with_the_epoch(dataset: BopDataset) -> None:
    config = ModelConfig(input_height=INPUT_HW[0], input_width=INPUT_HW[1])
    records = dataset.records("train")[:1]
    first = PoseDataset(records, dataset.models(), config, augment=STRONG, seed=4)
    second = PoseDataset(records, dataset.models(), config, augment=STRONG, seed=4)
    np.testing.assert_array_equal(first[0][0].numpy(), second[0][0].numpy())
    second.set_epoch(1)
    assert not np.array_equal(first[0][1].numpy(), second[0][1].numpy())


def test_pose_is_unchanged_by_augmentation(dataset: BopDataset, tmp_path: Path) -> None:
    config = ModelConfig(input_height=INPUT_HW[0], input_width=INPUT_HW[1])
    records = dataset.records("train")[:2]
    data = PoseDataset(records, dataset.models(), config, augment=STRONG, seed=2)
    for index, record in enumerate(records):
        _, _, target, meta = data[index]
        by_gt = {inst.gt_id: inst for inst in record.instances}
        for i, gt_id in enumerate(meta["gt_ids"]):
            np.testing.assert_allclose(target["rotations"][i].numpy(), by_gt[gt_id].R, atol=1e-6)
            np.testing.assert_allclose(target["translations"][i].numpy(), by_gt[gt_id].t_m, atol=1e-6)
