import dataclasses
import math

import pytest
import torch
import torch.nn.functional as F

from vgmr.models import Trigger, balanced_positive_weight, weighted_bce


def test_loss_matches_eq6_by_hand(cfg):
    # p = sigmoid(z) = 0.5, 0.75, 0.25; labels 1, 1, 0; w*alpha3 = 2:
    # L = -(1/3) (2 log 0.5 + 2 log 0.75 + log(1 - 0.25))
    logits = torch.tensor([0.0, math.log(3), -math.log(3)])
    labels = torch.tensor([1, 1, 0])
    expected = -(2 * math.log(0.5) + 2 * math.log(0.75) + math.log(0.75)) / 3
    assert weighted_bce(logits, labels, 2.0).item() == pytest.approx(expected, rel=1e-6)
    assert expected == pytest.approx(0.749780, abs=1e-6)
    trigger = Trigger(dataclasses.replace(cfg.trigger, positive_weight=2.0))
    assert trigger.loss(logits, labels).item() == pytest.approx(expected, rel=1e-6)
    # the same as torch's BCE with a positive-class weight
    reference = F.binary_cross_entropy_with_logits(logits, labels.float(), pos_weight=torch.tensor(2.0))
    assert weighted_bce(logits, labels, 2.0).item() == pytest.approx(reference.item(), rel=1e-6)


def test_loss_is_finite_for_saturated_logits():
    loss = weighted_bce(torch.tensor([80.0, -80.0]), torch.tensor([0, 1]), 1.0)
    assert torch.isfinite(loss) and loss.item() == pytest.approx(80.0, rel=1e-4)


def test_balanced_weight():
    assert balanced_positive_weight([1, 1, 1, 0]) == pytest.approx(1 / 3)
    assert balanced_positive_weight([1, 1]) == 1.0


def test_shapes_and_probabilities(cfg):
    trigger = Trigger(cfg.trigger)
    features = torch.randn(5, trigger.input_size)
    assert trigger(features).shape == (5,)
    probs = trigger.predict(features)
    assert probs.shape == (5,) and ((probs > 0) & (probs < 1)).all()
    assert sum(p.numel() for p in trigger.parameters()) == trigger.input_size * 64 + 64 + 64 + 1


def test_seeded_construction(cfg):
    a, b, c = Trigger(cfg.trigger, seed=1), Trigger(cfg.trigger, seed=1), Trigger(cfg.trigger, seed=2)
    features = torch.randn(3, a.input_size)
    assert torch.equal(a(features), b(features)) and not torch.equal(a(features), c(features))


def test_overfits_one_batch(cfg):
    torch.manual_seed(0)
    trigger = Trigger(cfg.trigger)
    hidden, labels = torch.randn(16, trigger.input_size), torch.randint(0, 2, (16,))
    optimizer = torch.optim.AdamW(trigger.parameters(), lr=1e-2)
    first = trigger.loss(trigger(hidden), labels).item()
    for _ in range(100):
        loss = trigger.loss(trigger(hidden), labels)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert loss.item() < first / 10


def test_save_load_round_trip(cfg, tmp_path):
    trigger = Trigger(cfg.trigger, seed=3)
    trigger.save_pretrained(tmp_path / "trigger")
    loaded = Trigger.from_pretrained(tmp_path / "trigger")
    hidden = torch.randn(4, trigger.input_size)
    assert torch.equal(trigger.predict(hidden), loaded.predict(hidden))
    assert loaded.config == trigger.config


def test_missing_and_corrupt_checkpoints_name_the_path(cfg, tmp_path, corrupt):
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nowhere")):
        Trigger.from_pretrained(tmp_path / "nowhere")
    Trigger(cfg.trigger).save_pretrained(tmp_path / "t")
    corrupt(tmp_path / "t" / "model.safetensors")
    with pytest.raises(ValueError, match=str(tmp_path / "t")):
        Trigger.from_pretrained(tmp_path / "t")
    Trigger(cfg.trigger).save_pretrained(tmp_path / "u")
    corrupt(tmp_path / "u" / "vgmr_config.json")
    with pytest.raises(ValueError, match=str(tmp_path / "u")):
        Trigger.from_pretrained(tmp_path / "u")


def test_confidence_features_of_known_candidates():
    from vgmr.models.trigger import LOG_PROB_FLOOR, confidence_features

    features = confidence_features([math.log(0.5), math.log(0.25), math.log(0.25)])
    # renormalised over the candidates: (0.5, 0.25, 0.25), entropy 1.5 ln 2
    assert features.tolist() == pytest.approx([math.log(0.5), math.log(2), 1.5 * math.log(2)], rel=1e-6)
    alone = confidence_features([-1.0])  # no second candidate: the floor stands in
    assert alone.tolist() == pytest.approx([-1.0, -1.0 - LOG_PROB_FLOOR, 0.0])
    assert confidence_features([-500.0, -600.0])[0] == LOG_PROB_FLOOR


@pytest.mark.parametrize("inputs, size", [("hidden", 64), ("confidence", 3), ("hidden+confidence", 67)])
def test_the_inputs_it_reads_set_its_input_size(cfg, inputs, size, tmp_path):
    trigger = Trigger(dataclasses.replace(cfg.trigger, inputs=inputs), seed=0)
    hidden = torch.randn(2, cfg.trigger.in_features)
    features = trigger.features(hidden if trigger.reads_hidden else None, [[-0.1, -2.0], [-1.0, -1.1]])
    assert trigger.input_size == size == features.shape[1] and trigger.reads_hidden == ("hidden" in inputs)
    if "confidence" in inputs:
        assert features[0, -3].item() == pytest.approx(-0.1) and features[1, -2].item() == pytest.approx(0.1)
    trigger.save_pretrained(tmp_path / inputs)
    loaded = Trigger.from_pretrained(tmp_path / inputs)
    assert loaded.config.inputs == inputs and torch.equal(loaded.predict(features), trigger.predict(features))


def test_a_trigger_that_reads_the_hidden_state_needs_one(cfg):
    with pytest.raises(ValueError, match="reads the hidden state"):
        Trigger(cfg.trigger).features(None, [[-0.1]])
