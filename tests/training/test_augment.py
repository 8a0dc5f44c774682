import numpy as np
import pytest

from vgmr.training import augment
from vgmr.training.augment import gaussian_blur


@pytest.fixture
def edges():
    images = np.zeros((3, 16, 16, 3), dtype=np.uint8)
    images[:, :, 8:] = 255  # a vertical edge
    images[1] = 255 - images[1]
    images[2, 4:6, 4:6] = 128
    return images


def _largest_step(images):
    return np.abs(np.diff(images.astype(int), axis=2)).max()


def test_a_blur_of_zero_width_is_the_image(edges):
    assert gaussian_blur(edges, 0.0) is edges


def test_a_blur_keeps_flat_images_and_the_shape_and_softens_edges(edges):
    flat = np.full((2, 8, 8, 3), 77, dtype=np.uint8)
    assert np.array_equal(gaussian_blur(flat, 1.5), flat)
    out = gaussian_blur(edges, 1.5)
    assert out.shape == edges.shape and out.dtype == np.uint8
    assert _largest_step(out) < _largest_step(edges) == 255
    assert 0 < out[0, 0, 7, 0] < 255 and out[0, 0, 0, 0] == 0  # the edge spreads, the far side stays


def test_images_are_blurred_alike_in_any_chunk(edges, monkeypatch):
    whole = gaussian_blur(edges, 2.0)
    monkeypatch.setattr(augment, "CHUNK", 1)
    assert np.array_equal(gaussian_blur(edges, 2.0), whole)
