import json

import pytest
import torch

from vgmr.config import load_config
from vgmr.errors import InputError
from vgmr.models import Critic, Trigger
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
    assert fresh.has_model("critic") and not fresh.has_model("trigger")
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
    assert not store.has_model("critic")
    with pytest.raises(FileNotFoundError, match="vgmr train critic") as error:
        store.stage_dir("critic")
    assert str(tmp_path / "results") in str(error.value) and str(tmp_path / "shipped") in str(error.value)
    with pytest.raises(FileNotFoundError, match="has not finished"):
        store.ship("critic")



@pytest.fixture
def store(cfg, tmp_path):
    """A store whose trigger stage finished training under `tmp_path` (nothing shipped)."""
    store = CheckpointStore(cfg, tmp_path / "results", shipped=tmp_path / "shipped")
    save_trigger(store, Trigger(cfg.trigger, seed=0))
    (store.trained_dir("trigger") / "done.json").write_text(json.dumps({"fingerprint": "abc"}))
    return store


def save_trigger(store, trigger):
    trigger.save_pretrained(store.trained_dir("trigger") / "best")


def test_the_weights_digest_follows_the_weights_and_the_fingerprint_does_not(store, cfg):
    digest = store.weights_digest("trigger")
    assert len(digest) == 16 and int(digest, 16) >= 0 and store.weights_digest("trigger") == digest
    save_trigger(store, Trigger(cfg.trigger, seed=1))
    assert store.weights_digest("trigger") != digest and store.fingerprint("trigger") == "abc"
    save_trigger(store, Trigger(cfg.trigger, seed=0))
    assert store.weights_digest("trigger") == digest


def test_weights_with_nan_are_refused_naming_the_file(store, cfg):
    assert isinstance(store.load_trigger(), Trigger)
    damaged = Trigger(cfg.trigger, seed=0)
    with torch.no_grad():
        damaged.net[0].weight[0, 0] = float("nan")
    save_trigger(store, damaged)
    weights = store.trained_dir("trigger") / "best" / "model.safetensors"
    with pytest.raises(InputError, match=rf"{weights}: tensor 'net.0.weight' holds NaN or inf values.*vgmr train "
                                         "trigger"):
        store.load_trigger()


def test_unreadable_weights_or_record_are_errors_naming_the_file(store, corrupt):
    weights = store.trained_dir("trigger") / "best" / "model.safetensors"
    corrupt(weights)
    with pytest.raises(InputError, match=rf"{weights}: not a readable safetensors file"):
        store.load_trigger()
    done = store.trained_dir("trigger") / "done.json"
    done.write_text("{")
    with pytest.raises(InputError, match=rf"{done} is not valid JSON .*train it again"):
        store.fingerprint("trigger")
