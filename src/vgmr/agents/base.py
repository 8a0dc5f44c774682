"""The agent interface every method shares, the episode memory the VLM agents share, and the
uniformly random floor."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from vgmr.env import all_actions
from vgmr.models import Proposal
from vgmr.planner.observed import ObservedTransitions, without_refused


class Agent(Protocol):
    """Chooses the next action from what a policy may see.

    `obs`: the env observation ("image", "goal_image": uint8 (H, W, 3)) plus
    "colors", the task's piece colours (the prompts list them). `history`: every
    action executed so far in the episode, oldest first. Returns the action text
    and an info dict (what was proposed, whether reflection ran, timings, ...).
    """

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]: ...


class RemembersEpisode:
    """An agent that may read the episode memory: `act` tells `observed` what the camera showed
    after the last action, asks `_act` for the next one and remembers it.

    The memory is this project's addition to the paper's planner, and every VLM method reads it
    the same way (`planner.avoid_refused`: an action after which the image stayed as it was is not
    chosen again at that image; `planner.replay_observed`: an imagined future replays the
    transitions the episode has shown). With both off, `observed` is kept but never read.
    """

    observed: ObservedTransitions

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        self.observed.observe(obs["image"], history)
        action, info = self._act(obs, history)
        self.observed.chose(obs["image"], action)
        return action, info

    def _act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        raise NotImplementedError

    def _propose_unrefused(self, policy: Any, context: Any, avoid_refused: bool,
                           width: int) -> tuple[Proposal, Proposal, set[str]]:
        """The policy's proposal, the same without the actions this image refused (`avoid_refused`), and
        those actions. Only an image that refused something needs the `width` candidates; elsewhere the
        top one is the answer."""
        refused = self.observed.refused(context.image) if avoid_refused else set()
        proposal = policy.propose([context], width=width if refused else 1)[0]
        return proposal, without_refused(proposal, refused), refused


class RandomAgent:
    """Uniformly random well-formed actions over the task's colours: the floor of Fig. 3."""

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        actions = all_actions(obs["colors"])
        action = actions[int(self.rng.integers(len(actions)))]
        return action, {"proposed": action, "final": action, "reflected": False}
