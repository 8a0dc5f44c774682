"""Settings every test shares: offscreen EGL rendering, no hub, one torch thread."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest  # noqa: E402
import torch  # noqa: E402


@pytest.fixture(autouse=True)
def one_thread():
    """Run each test on one intra-op thread, then restore the caller's setting.

    Tiny models gain nothing from a second thread, and when another process holds the
    other core, OpenMP's waiting makes a 2-thread step 10-100x slower.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
