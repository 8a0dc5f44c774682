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


def test_pretraining_batches_are_read_from_stored_expert_episodes_of_both_kinds():
    from vgmr.benchmarks.stages import pretraining_batches
    from vgmr.models import VLMPolicy

    config = load_config("smoke")
    rows = {name: (value, unit) for name, value, unit in
            pretraining_batches(config, VLMPolicy(config.vlm, seed=0), repeats=1, tasks=2)}
    image_tokens = 2 * (config.env.image_size // config.vlm.patch_size) ** 2  # the goal and the current image
    for kind in ("propose", "describe"):
        prefix = f"pretrain, stored {kind} examples: "
        assert {name[len(prefix):] for name in rows if name.startswith(prefix)} == {
            "read a batch", "build the batch", "tokens a sequence", "training step"}
        tokens, unit = rows[prefix + "tokens a sequence"]
        assert unit == "tokens" and tokens > image_tokens  # both images and a prompt
        assert all(rows[prefix + part][0] > 0 for part in ("read a batch", "build the batch", "training step"))


def test_the_bfloat16_lever_runs_the_same_loss_under_autocast():
    import torch

    from vgmr.benchmarks.stages import _in_bfloat16

    layer = torch.nn.Linear(4, 4)
    loss = lambda: layer(torch.ones(2, 4)).sum()  # noqa: E731
    assert loss().dtype == torch.float32 and _in_bfloat16(loss)().dtype == torch.bfloat16
    assert torch.allclose(_in_bfloat16(loss)().float(), loss(), rtol=0.02)


def test_two_precisions_steps_take_turns_after_one_warm_up_each():
    import torch

    from vgmr.benchmarks.stages import _timed_steps_in_turn

    layer, calls = torch.nn.Linear(4, 4), []

    def loss(name):
        return lambda: calls.append(name) or layer(torch.ones(2, 4)).sum()

    seconds = _timed_steps_in_turn(layer.parameters(), {"a": loss("a"), "b": loss("b")}, lr=1e-3, repeats=3)
    assert calls == ["a", "b"] * 4  # a warm-up of each, then the timed steps in turn
    assert set(seconds) == {"a", "b"} and all(value > 0 for value in seconds.values())
