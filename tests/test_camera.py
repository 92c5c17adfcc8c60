"""The shared image-and-K geometry of model/camera.py (numpy only)."""

from __future__ import annotations

import numpy as np
import pytest

from model import camera
from model.rotations import random_rotation


@pytest.mark.parametrize(
    ("src", "dst"),
    [((480, 640), (512, 640)), ((480, 640), (640, 640)), ((720, 1280), (384, 384)), ((300, 200), (256, 192))],
)
def test_letterbox_maps_image_corners_onto_content_and_keeps_aspect(src, dst):
    A, (content_h, content_w) = camera.letterbox_transform(src, dst)
    corners = np.array([[0.0, 0.0], [src[1], src[0]]])
    mapped = camera.transform_points(corners, A)
    pad_x, pad_y = A[0, 2], A[1, 2]
    np.testing.assert_allclose(mapped[0], [pad_x, pad_y])
    np.testing.assert_allclose(mapped[1], [pad_x + content_w, pad_y + content_h])
    assert content_w <= dst[1] and content_h <= dst[0]
    assert abs(A[0, 0] - A[1, 1]) < 2.0 / min(src)  # aspect ratio kept up to whole-pixel rounding


def test_transformed_intrinsics_project_like_the_transformed_pixels():
    rng = np.random.default_rng(0)
    K = camera.intrinsics_from_params(1066.8, 1067.5, 312.99, 241.31)
    A, _ = camera.letterbox_transform((480, 640), (384, 512))
    points = rng.uniform([-0.2, -0.2, 0.6], [0.2, 0.2, 1.2], size=(50, 3))
    direct = camera.project(points, camera.transform_intrinsics(K, A))
    via_pixels = camera.transform_points(camera.project(points, K), A)
    np.testing.assert_allclose(direct, via_pixels, atol=1e-9)


def test_warp_image_moves_a_pixel_where_transform_points_says():
    image = np.zeros((480, 640, 3), np.uint8)
    image[200:204, 300:304] = 255  # a 4x4 block whose centre is (302, 202) in continuous coordinates
    A = camera.scale_translate(0.5, 0.5, 10.0, 20.0)
    warped = camera.warp_image(image, A, (300, 400), pad_value=0)
    ys, xs = np.nonzero(warped[..., 0] > 100)
    centre = np.array([xs.mean() + 0.5, ys.mean() + 0.5])
    np.testing.assert_allclose(centre, camera.transform_points([302.0, 202.0], A), atol=0.5)


def test_letterbox_round_trips_boxes_and_pads_with_the_mean_colour():
    image = np.full((480, 640, 3), 255, np.uint8)
    boxed = camera.letterbox(image, camera.intrinsics_from_params(500, 500, 320, 240), (512, 512))
    assert boxed.image.shape == (512, 512, 3)
    np.testing.assert_array_equal(boxed.image[0, 0], camera.LETTERBOX_PAD_RGB)
    box = np.array([[10.0, 20.0, 300.0, 400.0]])
    in_network = camera.transform_boxes_xyxy(box, boxed.transform)
    np.testing.assert_allclose(boxed.boxes_to_original(in_network), box, atol=1e-9)


@pytest.mark.parametrize(
    ("src", "dst"), [((480, 640), (640, 640)), ((480, 640), (512, 640)), ((240, 320), (256, 320))]
)
def test_letterbox_at_scale_one_copies_exactly_the_warps_pixels(src, dst):
    image = np.random.default_rng(3).integers(0, 256, (*src, 3), dtype=np.uint8)
    boxed = camera.letterbox(image, camera.intrinsics_from_params(500, 500, 320, 240), dst)
    A, _ = camera.letterbox_transform(src, dst)
    assert boxed.transform[0, 0] == boxed.transform[1, 1] == 1.0
    np.testing.assert_array_equal(boxed.image, camera.warp_image(image, A, dst, interpolation="linear"))


@pytest.mark.parametrize("allocentric", [True, False])
def test_pose_encoding_round_trips_for_any_camera_and_size(allocentric):
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = random_rotation(rng)
        t = rng.uniform([-0.3, -0.3, 0.4], [0.3, 0.3, 2.0])
        K = camera.intrinsics_from_params(*rng.uniform([300, 300, 100, 100], [1500, 1500, 600, 400]))
        hw = (int(rng.integers(2, 12)) * 64, int(rng.integers(2, 12)) * 64)
        targets = camera.encode_pose(R, t, K, hw, canonical_focal=1000.0, allocentric=allocentric)
        R_back, t_back = camera.decode_pose(targets, K, hw, canonical_focal=1000.0, allocentric=allocentric)
        np.testing.assert_allclose(R_back, R, atol=1e-10)
        np.testing.assert_allclose(t_back, t, rtol=1e-10)


def test_depth_targets_scale_with_focal_length_and_decode_to_the_same_translation():
    R = random_rotation(np.random.default_rng(2))
    t = np.array([0.05, -0.02, 0.9])
    K1 = camera.intrinsics_from_params(600.0, 600.0, 320.0, 256.0)
    K2 = camera.intrinsics_from_params(900.0, 900.0, 320.0, 256.0)  # 1.5 f
    hw = (512, 640)
    a = camera.encode_pose(R, t, K1, hw, canonical_focal=1000.0)
    b = camera.encode_pose(R, t, K2, hw, canonical_focal=1000.0)
    ratio = np.exp(a.log_canonical_depth - b.log_canonical_depth)
    assert ratio == pytest.approx(1.5, rel=1e-12)
    np.testing.assert_allclose(camera.decode_pose(a, K1, hw, 1000.0)[1], t, rtol=1e-12)
    np.testing.assert_allclose(camera.decode_pose(b, K2, hw, 1000.0)[1], t, rtol=1e-12)


def test_rotation_to_ray_maps_the_optical_axis_onto_the_ray():
    rng = np.random.default_rng(3)
    rays = rng.uniform([-1, -1, 0.2], [1, 1, 1], size=(20, 3))
    R = camera.rotation_to_ray(rays)
    unit = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    np.testing.assert_allclose(R @ np.array([0.0, 0.0, 1.0]), unit, atol=1e-12)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


@pytest.mark.parametrize(
    "K", [np.eye(2), [[0, 0, 1], [0, 1, 1], [0, 0, 1]], [[np.nan, 0, 1], [0, 1, 1], [0, 0, 1]]]
)
def test_invalid_intrinsics_are_rejected(K):
    with pytest.raises(ValueError):
        camera.as_intrinsics(K)
