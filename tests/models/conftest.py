"""Shared fixtures of the model tests: the smoke configuration, seeded images, file damage."""

import numpy as np
import pytest

from vgmr.config import load_config


@pytest.fixture(scope="session")
def cfg():
    return load_config("smoke")


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def images(rng):
    """images(count, size) -> uint8 (count, size, size, 3) noise, seeded per test."""
    return lambda count, size: rng.integers(0, 256, (count, size, size, 3), dtype=np.uint8)


@pytest.fixture
def corrupt():
    """corrupt(path) overwrites a checkpoint file with bytes no loader accepts."""
    return lambda path: path.write_bytes(b"not a checkpoint")
