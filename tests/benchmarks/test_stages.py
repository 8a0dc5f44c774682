import pytest

from vgmr.benchmarks.stages import projected_seconds
from vgmr.config import load_config


def test_a_projection_counts_the_recorded_rows_and_epochs_in_steps_of_the_stages_batch():
    config = load_config("default")
    batch = config.train_critic.batch_size
    record = {"stages": {"critic": {"n_train": 10 * batch + 1, "epochs": [{}, {}], "seconds": 99.0}}}
    assert projected_seconds(config, "critic", 0.5, record) == pytest.approx((11 * 2 * 0.5, 99.0))
    record["stages"]["reflectvlm"] = {"n_train": config.train_posttrain.batch_size, "epochs": [{}], "seconds": 1.0}
    assert projected_seconds(config, "reflectvlm", 2.0, record) == pytest.approx((2.0, 1.0))  # posttrain's batches
    assert projected_seconds(config, "dynamics", 0.5, record) is None  # not trained there
