"""The shared frame normaliser equals the textbook formula and rejects what is not an RGB frame."""

import numpy as np
import pytest

from model.image_tensor import to_network_tensor

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def test_matches_the_formula_channel_by_channel() -> None:
    image = np.random.default_rng(0).integers(0, 256, (7, 11, 3), dtype=np.uint8)
    expected = ((image / 255.0 - np.array(MEAN)) / np.array(STD)).transpose(2, 0, 1)
    tensor = to_network_tensor(image, MEAN, STD)
    assert tensor.dtype == np.float32 and tensor.shape == (3, 7, 11) and tensor.flags.c_contiguous
    np.testing.assert_allclose(tensor, expected, rtol=0, atol=2e-6)


def test_writes_into_a_given_buffer() -> None:
    image = np.full((2, 3, 3), 255, dtype=np.uint8)
    out = np.zeros((3, 2, 3), dtype=np.float32)
    assert to_network_tensor(image, MEAN, STD, out=out) is out
    np.testing.assert_allclose(out[1], (1 - MEAN[1]) / STD[1], rtol=1e-6)


@pytest.mark.parametrize("shape", [(4, 4), (4, 4, 4), (4, 4, 1)])
def test_rejects_non_rgb(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="RGB"):
        to_network_tensor(np.zeros(shape, dtype=np.uint8), MEAN, STD)


def test_rejects_a_wrong_buffer() -> None:
    with pytest.raises(ValueError, match="out must be"):
        to_network_tensor(np.zeros((2, 2, 3), np.uint8), MEAN, STD, out=np.zeros((3, 2, 2), np.float64))
