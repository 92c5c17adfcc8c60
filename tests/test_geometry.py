"""The torch pose decoding (model/geometry.py) against the numpy conventions (model/camera.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model import camera, geometry

CANONICAL_FOCAL = 1000.0


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def random_case(rng: np.random.Generator):
    height, width = (int(rng.integers(2, 15)) * 64 for _ in range(2))
    fx, fy = rng.uniform(200, 1500, size=2)
    K = camera.intrinsics_from_params(fx, fy, rng.uniform(0.3, 0.7) * width, rng.uniform(0.3, 0.7) * height)
    t = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.3, 3.0)])
    return random_rotation(rng), t, K, (height, width)


def decode_torch(targets: camera.PoseTargets, K, input_hw, allocentric: bool):
    rot6d = geometry.matrix_to_rot6d(torch.from_numpy(targets.rotation))[None, None]
    R, t = geometry.decode_pose(
        rot6d,
        torch.from_numpy(targets.center)[None, None],
        torch.tensor([[targets.log_canonical_depth]], dtype=torch.float64),
        torch.from_numpy(K)[None],
        input_hw,
        CANONICAL_FOCAL,
        allocentric,
    )
    return R[0, 0].numpy(), t[0, 0].numpy()


@pytest.mark.parametrize("allocentric", [True, False])
def test_decoding_encoded_targets_returns_the_pose(allocentric):
    rng = np.random.default_rng(7)
    for _ in range(50):
        R, t, K, input_hw = random_case(rng)
        targets = camera.encode_pose(R, t, K, input_hw, CANONICAL_FOCAL, allocentric)
        R_dec, t_dec = decode_torch(targets, K, input_hw, allocentric)
        np.testing.assert_allclose(t_dec, t, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(R_dec, R, atol=1e-10)
        R_np, t_np = camera.decode_pose(targets, K, input_hw, CANONICAL_FOCAL, allocentric)
        np.testing.assert_allclose(t_dec, t_np, atol=1e-12)
        np.testing.assert_allclose(R_dec, R_np, atol=1e-12)


def test_depth_target_follows_the_focal_length_and_t_does_not():
    rng = np.random.default_rng(3)
    R, t, K, input_hw = random_case(rng)
    K_long = K.copy()
    K_long[0, 0] *= 1.5
    K_long[1, 1] *= 1.5
    short = camera.encode_pose(R, t, K, input_hw, CANONICAL_FOCAL)
    long = camera.encode_pose(R, t, K_long, input_hw, CANONICAL_FOCAL)
    # a 1.5x focal length sees the object 1.5x larger: the canonical depth is exactly 1/1.5
    assert np.exp(short.log_canonical_depth) / np.exp(long.log_canonical_depth) == pytest.approx(
        1.5, rel=1e-12
    )
    _, t_short = decode_torch(short, K, input_hw, True)
    _, t_long = decode_torch(long, K_long, input_hw, True)
    np.testing.assert_allclose(t_short, t, rtol=1e-10)
    np.testing.assert_allclose(t_long, t, rtol=1e-10)


def test_rot6d_is_the_first_two_columns():
    rng = np.random.default_rng(0)
    R = torch.from_numpy(random_rotation(rng))
    rot6d = geometry.matrix_to_rot6d(R)
    assert torch.equal(rot6d, torch.cat([R[:, 0], R[:, 1]]))
    noisy = rot6d * 2.0 + torch.tensor([0.0, 0.0, 0.0, 0.05, -0.02, 0.01], dtype=torch.float64)
    torch.testing.assert_close(geometry.rot6d_to_matrix(noisy)[:, 0], R[:, 0])  # b1 keeps the direction


def test_rotation_to_ray_matches_numpy():
    rng = np.random.default_rng(1)
    directions = rng.normal(size=(20, 3))
    directions[:, 2] = np.abs(directions[:, 2]) + 0.1
    expected = camera.rotation_to_ray(directions)
    actual = geometry.rotation_to_ray(torch.from_numpy(directions)).numpy()
    np.testing.assert_allclose(actual, expected, atol=1e-12)
