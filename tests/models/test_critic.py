import dataclasses

import pytest
import torch

from vgmr.models import Critic

PLANS = [["pick up red", "insert red"], ["done"], ["pick up blue", "reorient blue", "insert blue"]]


def test_resnet34_layout_and_shapes(cfg, images):
    critic = Critic(cfg.critic)
    assert critic.resnet.config.depths == [3, 4, 6, 3]
    assert critic.resnet.config.layer_type == "basic" and critic.resnet.config.num_channels == 9
    size = cfg.critic.image_size
    critic.eval()
    with torch.no_grad():
        out = critic(images(3, size), images(3, size), images(3, size), PLANS)
    assert out.shape == (3,) and out.dtype == torch.float32


def test_the_plan_changes_the_estimate_and_is_required(cfg, images):
    critic = Critic(cfg.critic, seed=1).eval()
    batch = [images(3, cfg.critic.image_size)] * 3
    with torch.no_grad():
        assert not torch.equal(critic(*batch, PLANS), critic(*batch, PLANS[::-1]))
    with pytest.raises(ValueError, match="reads plans"):
        critic(*batch)
    with pytest.raises(ValueError, match="not actions"):
        critic(*batch, [["fly red"], ["done"], ["done"]])


def test_an_images_only_critic_is_the_paper_s(cfg, images):
    critic = Critic(dataclasses.replace(cfg.critic, plan_embedding_size=0)).eval()
    assert not critic.reads_plan and not hasattr(critic, "action_embedding")
    batch = [images(2, cfg.critic.image_size)] * 3
    with torch.no_grad():
        assert critic(*batch).shape == (2,)


def test_a_critic_that_does_not_read_futures_values_the_plan_from_the_current_image(cfg, images):
    size = cfg.critic.image_size
    current, goal = images(3, size), images(3, size)
    futures = [images(3, size), images(3, size)]
    reading = Critic(cfg.critic, seed=1).eval()
    blind = Critic(dataclasses.replace(cfg.critic, reads_future=False), seed=1).eval()
    with torch.no_grad():
        assert not torch.equal(reading(current, futures[0], goal, PLANS), reading(current, futures[1], goal, PLANS))
        assert torch.equal(blind(current, futures[0], goal, PLANS), blind(current, futures[1], goal, PLANS))
        assert torch.equal(blind(current, futures[0], goal, PLANS), reading(current, current, goal, PLANS))


def test_paper_widths_are_resnet34(tmp_path):
    from vgmr.config import load_config

    paper = load_config("paper").critic
    assert paper.hidden_sizes == [64, 128, 256, 512] and paper.depths == [3, 4, 6, 3]


def test_overfits_one_batch(cfg, images):
    critic = Critic(cfg.critic, seed=0)
    size = cfg.critic.image_size
    batch = (images(8, size), images(8, size), images(8, size))
    targets = torch.tensor([-2.0, -1.0, 0.0, 1.0, 2.0, 3.0, 1.0, -1.0])
    plans = [PLANS[i % 3] for i in range(8)]
    optimizer = torch.optim.AdamW(critic.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = critic.loss(*batch, targets, plans)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / 10


def test_save_load_round_trip(cfg, images, tmp_path):
    critic = Critic(cfg.critic, seed=5).eval()
    size = cfg.critic.image_size
    batch = (images(2, size), images(2, size), images(2, size), PLANS[:2])
    critic.save_pretrained(tmp_path / "critic")
    loaded = Critic.from_pretrained(tmp_path / "critic")
    assert not loaded.training and loaded.config == critic.config
    with torch.no_grad():
        assert torch.equal(critic(*batch), loaded(*batch))


def test_missing_and_corrupt_checkpoints_name_the_path(cfg, tmp_path, corrupt):
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "missing")):
        Critic.from_pretrained(tmp_path / "missing")
    Critic(cfg.critic).save_pretrained(tmp_path / "c")
    corrupt(tmp_path / "c" / "model.safetensors")
    with pytest.raises(ValueError, match=str(tmp_path / "c")):
        Critic.from_pretrained(tmp_path / "c")


def test_rejects_non_uint8_images(cfg):
    critic = Critic(cfg.critic)
    bad = torch.zeros(1, 64, 64, 3).numpy()
    with pytest.raises(ValueError, match="uint8"):
        critic(bad, bad, bad, [["done"]])
