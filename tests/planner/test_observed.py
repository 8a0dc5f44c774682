"""The episode's observed transitions, and the dynamics that replay them."""

import numpy as np

from vgmr.planner.observed import ObservedTransitions, Replaying

BOARD, HOLDING, OTHER = (np.full((4, 4, 3), v, np.uint8) for v in (0, 1, 2))


class CountingDynamics:
    """Imagines OTHER for every pair, and counts the pairs it was asked for."""

    def __init__(self):
        self.asked = []

    def imagine(self, images, actions, states=None, generator=None, goal_images=None):
        self.asked += list(actions)
        return np.stack([OTHER] * len(actions))


def episode(*steps):
    """An ObservedTransitions that saw `steps` (image, action, next image) one after another."""
    observed, history = ObservedTransitions(), []
    for image, action, after in steps:
        observed.observe(image, history)
        observed.chose(image, action)
        history.append(action)
        observed.observe(after, history)
    return observed


def test_transitions_are_kept_for_the_episode_and_refusals_are_the_ones_that_changed_nothing():
    observed = episode((BOARD, "pick up red", HOLDING), (HOLDING, "insert red", HOLDING),
                       (HOLDING, "put down red", BOARD))
    assert np.array_equal(observed.next_image(BOARD.copy(), "pick up red"), HOLDING)
    assert observed.next_image(BOARD, "pick up blue") is None
    assert observed.refused(HOLDING) == {"insert red"} and observed.refused(BOARD) == set()
    observed.observe(BOARD, [])  # a new episode forgets
    assert observed.next_image(BOARD, "pick up red") is None and observed.refused(HOLDING) == set()


def test_replaying_answers_seen_pairs_as_seen_and_asks_the_model_for_the_others_in_one_batch():
    model = CountingDynamics()
    replaying = Replaying(model, episode((BOARD, "pick up red", HOLDING), (HOLDING, "insert red", HOLDING)))
    images = np.stack([BOARD, HOLDING, BOARD, HOLDING])
    out = replaying.imagine(images, ["pick up red", "insert red", "pick up blue", "put down red"])
    assert [np.array_equal(a, b) for a, b in zip(out, [HOLDING, HOLDING, OTHER, OTHER])] == [True] * 4
    assert model.asked == ["pick up blue", "put down red"]
