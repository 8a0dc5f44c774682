import json

import pytest
import torch

from vgmr.config import load_config
from vgmr.models import Critic
from vgmr.models.store import CheckpointStore


def _train_critic(store: CheckpointStore, seed: int, fingerprint: str) -> Critic:
    """A stand-in for a finished training: weights in best/, done.json written last."""
    critic = Critic(store.config.critic, seed=seed)
    out = store.trained_dir("critic")
    critic.save_pretrained(out / "best")
    (out / "metrics.csv").write_text("epoch,val_loss\n1,0.5\n")
    (out / "done.json").write_text(json.dumps({"fingerprint": fingerprint}))
    return critic


def _weights(critic: Critic) -> list[torch.Tensor]:
    return [p.detach().clone() for p in critic.parameters()]


def test_a_shipped_model_is_found_when_none_is_trained(tmp_path):
    config = load_config("smoke")
    trainer = CheckpointStore(config, tmp_path / "results", shipped=tmp_path / "shipped")
    trained = _train_critic(trainer, seed=1, fingerprint="abc")
    shipped_dir = trainer.ship("critic")
    assert shipped_dir == tmp_path / "shipped" / "smoke" / "critic"
    assert not (shipped_dir / "state").exists() and (shipped_dir / "metrics.csv").exists()

    fresh = CheckpointStore(config, tmp_path / "fresh-clone-results", shipped=tmp_path / "shipped")
    assert fresh.is_shipped("critic") and fresh.fingerprint("critic") == "abc"
    for a, b in zip(_weights(fresh.load_critic()), _weights(trained)):
        assert torch.equal(a, b)


def test_a_trained_model_takes_precedence_over_the_shipped_one(tmp_path):
    config = load_config("smoke")
    store = CheckpointStore(config, tmp_path / "results", shipped=tmp_path / "shipped")
    _train_critic(store, seed=1, fingerprint="old")
    store.ship("critic")
    _train_critic(store, seed=2, fingerprint="new")
    assert not store.is_shipped("critic") and store.fingerprint("critic") == "new"


def test_a_missing_model_names_both_places(tmp_path):
    store = CheckpointStore(load_config("smoke"), tmp_path / "results", shipped=tmp_path / "shipped")
    with pytest.raises(FileNotFoundError, match="vgmr train critic") as error:
        store.stage_dir("critic")
    assert str(tmp_path / "results") in str(error.value) and str(tmp_path / "shipped") in str(error.value)
    with pytest.raises(FileNotFoundError, match="has not finished"):
        store.ship("critic")
