"""The perception head as a model: whether an insertion is allowed, from what it reads."""

import numpy as np
import torch

from vgmr.config import load_config
from vgmr.env import COLORS
from vgmr.models import VLMPolicy
from vgmr.models.perception import PLACEMENT_CLASSES, Perception

I = {color: i for i, color in enumerate(COLORS)}
SURE = 20.0  # a logit that reads as certain


class _Reads(Perception):
    """A perception model whose head reads what it is told: red goes in before blue, and the
    placements given per colour (every other colour absent)."""

    def __init__(self, placements: dict[str, str]):
        super().__init__(VLMPolicy(load_config("smoke").vlm, seed=0))
        self.placements = placements

    def predict(self, batch):
        n, c = len(batch["image"]), len(COLORS)
        before = torch.full((n, c, c), -SURE)
        before[:, I["red"], I["blue"]] = SURE
        placement = torch.full((n, c, len(PLACEMENT_CLASSES)), -SURE)
        placement[:, :, PLACEMENT_CLASSES.index("absent")] = SURE
        for color, where in self.placements.items():
            placement[:, I[color]] = -SURE
            placement[:, I[color], PLACEMENT_CLASSES.index(where)] = SURE
        return before, placement, torch.zeros(n, c)


def _accept(placements: dict[str, str], actions: list[str], pick_ups: bool = False) -> np.ndarray:
    images = np.zeros((len(actions), 8, 8, 3), dtype=np.uint8)
    return _Reads(placements).accept_probabilities_by_order(images, images, actions, pick_ups=pick_ups)


def test_an_insertion_needs_the_piece_upright_in_hand_and_the_order():
    red_out = {"red": "upright", "blue": "held upright"}
    assert _accept(red_out, ["insert blue"])[0] < 1e-6  # red must go in first
    assert _accept({"red": "inserted", "blue": "held upright"}, ["insert blue"])[0] > 0.999
    assert _accept({"red": "held upright", "blue": "upright"}, ["insert red"])[0] > 0.999  # blue after red: fine
    assert _accept({"red": "held upright", "blue": "inserted"}, ["insert red"])[0] < 1e-6  # blue is in the way
    assert _accept({"red": "inserted", "blue": "held lying"}, ["insert blue"])[0] < 1e-6  # lying: reorient first
    assert _accept({"red": "inserted", "blue": "upright"}, ["insert blue"])[0] < 1e-6  # not in the hand


def test_a_pick_up_needs_an_empty_hand_and_nothing_holding_the_piece_in():
    def pick_up(placements, action):
        return _accept(placements, [action], pick_ups=True)[0]

    assert pick_up({"red": "inserted", "blue": "inserted"}, "pick up red") < 1e-6  # blue, in after red, holds it
    assert pick_up({"red": "inserted", "blue": "upright"}, "pick up red") > 0.999
    assert pick_up({"red": "inserted", "blue": "inserted"}, "pick up blue") > 0.999  # red goes in before: no hold
    assert pick_up({"red": "upright", "blue": "upright"}, "pick up red") > 0.999  # on the table
    assert pick_up({"red": "upright", "blue": "held upright"}, "pick up red") < 1e-6  # the hand is full
    assert pick_up({"red": "inserted", "blue": "held lying"}, "pick up red") < 1e-6


def test_other_actions_are_left_to_the_validity_model():
    said = _accept({"red": "upright", "blue": "held upright"}, ["pick up red", "insert blue", "done"])
    assert np.isnan(said[[0, 2]]).all() and said[1] < 1e-6
    with_pick_ups = _accept({"red": "upright", "blue": "held upright"}, ["pick up red", "reorient blue"], pick_ups=True)
    assert with_pick_ups[0] < 1e-6 and np.isnan(with_pick_ups[1])


def test_a_saved_head_loads_as_a_perception_model(tmp_path):
    policy = VLMPolicy(load_config("smoke").vlm, seed=0)
    model = Perception(policy).eval()
    model.save_pretrained(tmp_path)
    loaded = Perception.from_pretrained(tmp_path, load_config("smoke").vlm)
    images = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    with torch.no_grad():
        for got, want in zip(loaded.predict({"goal_image": images, "image": images[::-1]}),
                             model.predict({"goal_image": images, "image": images[::-1]})):
            torch.testing.assert_close(got, want)
