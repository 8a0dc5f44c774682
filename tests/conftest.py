"""Settings every test shares (offscreen EGL rendering, no hub, one torch thread), one trained smoke pipeline and
hand-made episodes."""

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


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """Every stage trained at smoke, once for the whole run; a test that changes it works on a copy."""
    from vgmr.config import load_config
    from vgmr.training.pipeline import STAGES, Pipeline

    pipeline = Pipeline(load_config("smoke"), results=tmp_path_factory.mktemp("results"))
    for stage in STAGES:
        pipeline.run(stage)
    return pipeline


@pytest.fixture
def episodes():
    """episodes(successes, first_seed=0) -> whole episode rows of the random floor, one task a success, on
    configuration 0 of the seeds from `first_seed` on."""
    import pandas as pd

    from vgmr.evaluation.episode_files import COLUMNS

    def frame(successes: list[int], first_seed: int = 0) -> pd.DataFrame:
        rows = [{"method": "random", "dynamics": "none", "task_seed": first_seed + i, "config": 0, "success": success,
                 "steps": 3, "sec_per_step": 0.1, "reflections": 0, "invalid_actions": 0, "fallbacks": 0,
                 "optimal_steps": 0, "optimal_from_proposal": 0, "revisions": "[]"}
                for i, success in enumerate(successes)]
        return pd.DataFrame(rows, columns=list(COLUMNS))

    return frame
