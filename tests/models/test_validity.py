import dataclasses

import numpy as np
import pytest
import torch

from vgmr.config import ValidityConfig
from vgmr.env import State, Task
from vgmr.models import ACTIONS, RefusalGate, ValidityModel, action_validity

# red lies under blue: red goes in first, and blue must come out before red can
TASK = Task.from_dict({
    "pieces": [{"color": "red", "kind": "beam"}, {"color": "blue", "kind": "beam"}],
    "dependencies": [["red", "blue"]],
    "initial": {"red": "upright", "blue": "upright"},
})


def verdicts(state: State) -> dict[str, bool]:
    accepted, scored = action_validity(TASK, state)
    return {action: bool(ok) for action, ok, known in zip(ACTIONS, accepted, scored) if known}


def test_the_rules_label_every_action_of_the_task():
    state = State((("red", "upright"), ("blue", "upright")), held="blue")
    labels = verdicts(state)
    assert set(labels) == {a for a in ACTIONS if a == "done" or a.split()[-1] in ("red", "blue")}
    assert labels["insert blue"] is False  # red must go in first
    assert labels["put down blue"] and not labels["pick up red"]  # the hand is full
    inserted = State((("red", "inserted"), ("blue", "inserted")))
    assert verdicts(inserted)["pick up blue"] and not verdicts(inserted)["pick up red"]  # blue holds red in place


def test_one_logit_per_action_and_a_masked_loss(cfg, images):
    model = ValidityModel(cfg.validity, seed=0).eval()
    size = cfg.validity.image_size
    with torch.no_grad():
        assert model(images(3, size), images(3, size)).shape == (3, len(ACTIONS))
    accepted = np.zeros((3, len(ACTIONS)), dtype=bool)
    scored = np.zeros_like(accepted)
    scored[:, 0] = True
    loss = model.loss(images(3, size), images(3, size), accepted, scored)
    flipped = model.loss(images(3, size), images(3, size), ~accepted, scored)
    unscored = model.loss(images(3, size), images(3, size), ~accepted, np.zeros_like(scored))
    assert loss.item() != pytest.approx(flipped.item()) and unscored.item() == 0


def test_learns_which_image_refuses_which_action(cfg, images):
    """Two boards, opposite verdicts on the same two actions: the model must read the image."""
    model = ValidityModel(cfg.validity, seed=0)
    size = cfg.validity.image_size
    boards, goals = images(2, size), images(2, size)
    accepted = np.zeros((2, len(ACTIONS)), dtype=bool)
    accepted[0, 0] = accepted[1, 1] = True
    scored = np.zeros_like(accepted)
    scored[:, :2] = True
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for _ in range(80):
        loss = model.loss(boards, goals, accepted, scored)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()
    probabilities = model.accept_probabilities(boards, goals, [ACTIONS[0], ACTIONS[0]])
    assert probabilities[0] > 0.5 > probabilities[1]
    assert model.accepts(boards, goals, [ACTIONS[0], ACTIONS[0]]).tolist() == [True, False]
    assert model.accepts(boards, goals, [ACTIONS[1], ACTIONS[1]]).tolist() == [False, True]


class _Shifts:
    """A dynamics model that adds one to every pixel, and records what it was asked."""

    def __init__(self):
        self.asked = []

    def imagine(self, images, actions, states=None, generator=None, goal_images=None):
        self.asked.append((list(actions), goal_images.shape))
        return images + 1


class _Verdicts:
    def __init__(self, accepted, insert_threshold=0.0):
        self.accepted = np.array(accepted)
        self.config = ValidityConfig(insert_threshold=insert_threshold)

    def accepts(self, images, goal_images, actions):
        return self.accepted


def test_the_gate_keeps_the_image_where_the_action_is_refused(images):
    inner = _Shifts()
    gate = RefusalGate(inner, _Verdicts([True, False, True]))
    current = images(3, 8) // 2
    out = gate.imagine(current, ["insert red", "insert blue", "done"], goal_images=images(3, 8))
    assert np.array_equal(out[1], current[1])
    assert np.array_equal(out[[0, 2]], current[[0, 2]] + 1)
    assert inner.asked == [(["insert red", "done"], (2, 8, 8, 3))]  # only the accepted ones are imagined
    with pytest.raises(ValueError, match="goal images"):
        gate.imagine(current, ["done"] * 3)
    nothing = RefusalGate(inner, _Verdicts([False, False, False]))
    assert np.array_equal(nothing.imagine(current, ["done"] * 3, goal_images=current), current)
    assert len(inner.asked) == 1


class _Insertions:
    """A perception model that gives every insertion (and with `pick_ups` every pick-up) the same
    probability of being accepted."""

    def __init__(self, probability):
        self.probability = probability

    def accept_probabilities_by_order(self, images, goal_images, actions, pick_ups=False):
        verbs = ("insert", "pick up") if pick_ups else ("insert",)
        return np.array([self.probability if a.startswith(verbs) else np.nan for a in actions])


def test_with_a_perception_model_the_gate_leaves_insertions_to_it(images):
    actions, current = ["insert red", "pick up blue", "insert blue"], images(3, 8)
    validity = _Verdicts([False, True, True], insert_threshold=0.5)
    assert RefusalGate(_Shifts(), validity, _Insertions(0.7)).accepts(current, current, actions).tolist() == [
        True, True, True]
    assert RefusalGate(_Shifts(), validity, _Insertions(0.3)).accepts(current, current, actions).tolist() == [
        False, True, False]
    assert RefusalGate(_Shifts(), validity).accepts(current, current, actions).tolist() == [False, True, True]
    validity.config = dataclasses.replace(validity.config, order_pick_ups=True)
    assert RefusalGate(_Shifts(), validity, _Insertions(0.3)).accepts(current, current, actions).tolist() == [
        False, False, False]  # the pick-up is the perception head's to decide as well


def test_round_trip(cfg, tmp_path, images):
    model = ValidityModel(cfg.validity, seed=3).eval()
    model.save_pretrained(tmp_path)
    loaded = ValidityModel.from_pretrained(tmp_path)
    size = cfg.validity.image_size
    batch = (images(2, size), images(2, size))
    with torch.no_grad():
        assert torch.equal(model(*batch), loaded(*batch))
