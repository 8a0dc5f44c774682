"""Behavioural cloning: the VLM's top proposal, no reflection (Fig. 3's BC)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from vgmr.agents.base import RemembersEpisode
from vgmr.config import VLMConfig
from vgmr.models import Context, VLMPolicy
from vgmr.planner.observed import ObservedTransitions


class BCAgent(RemembersEpisode):
    """Executes the most probable well-formed action of the propose prompt; with `avoid_refused`,
    the most probable of the top-`width` that this image has not refused in the episode."""

    def __init__(self, policy: VLMPolicy, avoid_refused: bool = False, width: int = 1):
        self.policy, self.avoid_refused, self.width = policy, avoid_refused, width
        self.observed = ObservedTransitions()

    @classmethod
    def from_pretrained(cls, path: str | Path, config: VLMConfig) -> BCAgent:
        """BC with the policy saved in `path` (a checkpoint's `best/`), e.g. a probe's scratch model."""
        return cls(VLMPolicy.from_pretrained(path, config=config))

    def _act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        start = time.perf_counter()
        context = Context(obs["goal_image"], obs["image"], list(history), list(obs["colors"]))
        proposal, kept, _ = self._propose_unrefused(self.policy, context, self.avoid_refused, self.width)
        action = kept.actions[0]
        info = {"proposed": proposal.actions[0], "final": action, "reflected": False,
                "log_prob": proposal.log_probs[0], "seconds": {"propose": time.perf_counter() - start}}
        if action != proposal.actions[0]:
            info["avoided"] = proposal.actions[0]
        return action, info
