"""The agent interface every method shares, and the uniformly random floor."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from vgmr.env import all_actions


class Agent(Protocol):
    """Chooses the next action from what a policy may see.

    `obs`: the env observation ("image", "goal_image": uint8 (H, W, 3)) plus
    "colors", the task's piece colours (the prompts list them). `history`: every
    action executed so far in the episode, oldest first. Returns the action text
    and an info dict (what was proposed, whether reflection ran, timings, ...).
    """

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]: ...


class RandomAgent:
    """Uniformly random well-formed actions over the task's colours: the floor of Fig. 3."""

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        actions = all_actions(obs["colors"])
        action = actions[int(self.rng.integers(len(actions)))]
        return action, {"proposed": action, "final": action, "reflected": False}
