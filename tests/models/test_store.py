import json

import pytest
import torch

from vgmr.errors import InputError
from vgmr.models import Trigger
from vgmr.models.store import CheckpointStore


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
