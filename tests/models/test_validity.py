import dataclasses

import numpy as np
import pytest
import torch

from vgmr.env import State, Task
from vgmr.models import ACTIONS, RefusalGate, ValidityModel, action_validity
from vgmr.models.validity import VERB_PLANES, action_planes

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


CONDITIONINGS = pytest.mark.parametrize("conditioning", ["palette", "action"])


def _model(cfg, conditioning: str, seed: int = 0) -> ValidityModel:
    return ValidityModel(dataclasses.replace(cfg.validity, conditioning=conditioning), seed=seed)


@CONDITIONINGS
def test_one_logit_per_judged_action_and_a_masked_loss(cfg, images, conditioning):
    model = _model(cfg, conditioning).eval()
    size = cfg.validity.image_size
    with torch.no_grad():
        assert model(images(3, size), images(3, size), ["insert red", "done", "pick up blue"]).shape == (3,)
    accepted = np.zeros((3, len(ACTIONS)), dtype=bool)
    scored = np.zeros_like(accepted)
    scored[:, 0] = True
    torch.manual_seed(0)
    loss = model.loss(images(3, size), images(3, size), accepted, scored)
    torch.manual_seed(0)
    flipped = model.loss(images(3, size), images(3, size), ~accepted, scored)
    assert loss.item() != pytest.approx(flipped.item())
    if conditioning == "palette":
        assert model.loss(images(3, size), images(3, size), ~accepted, np.zeros_like(scored)).item() == 0


def test_the_action_planes_mark_the_actions_colour_and_verb():
    red, grey = np.zeros((1, 4, 4, 3), dtype=np.uint8), np.full((1, 4, 4, 3), 128, dtype=np.uint8)
    red[0, :2] = (217, 25, 25)  # RGB["red"] in the top half
    planes = action_planes(np.concatenate([red, grey]), np.concatenate([grey, red]), ["insert red", "done"],
                           torch.device("cpu"))  # (2, 2 + V, 4, 4)
    assert planes.shape == (2, 2 + len(VERB_PLANES), 4, 4)
    assert planes[0, 0, :2].min() > 0.99 and planes[0, 0, 2:].max() < 0.01 and planes[0, 1].max() < 0.01
    assert planes[1, :2].max() == 0  # done has no colour
    assert planes[0, 2 + VERB_PLANES.index("insert")].min() == 1 and planes[1, 2 + VERB_PLANES.index("done")].min() == 1
    assert planes[:, 2:].sum() == 2 * 16


@CONDITIONINGS
def test_learns_which_image_refuses_which_action(cfg, images, conditioning):
    """Two boards, opposite verdicts on the same two actions: the model must read the image."""
    torch.manual_seed(0)
    model = _model(cfg, conditioning)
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
    def __init__(self, accepted):
        self.accepted = np.array(accepted)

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


@CONDITIONINGS
def test_round_trip(cfg, tmp_path, images, conditioning):
    model = _model(cfg, conditioning, seed=3).eval()
    model.save_pretrained(tmp_path)
    loaded = ValidityModel.from_pretrained(tmp_path)
    size = cfg.validity.image_size
    batch = (images(2, size), images(2, size), ["insert red", "reorient blue"])
    assert loaded.config.conditioning == conditioning
    with torch.no_grad():
        assert torch.equal(model(*batch), loaded(*batch))
