"""Behavioural cloning: the VLM's top proposal, no reflection (Fig. 3's BC)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from vgmr.config import VLMConfig
from vgmr.models import Context, VLMPolicy


class BCAgent:
    """Executes the most probable well-formed action of the propose prompt."""

    def __init__(self, policy: VLMPolicy):
        self.policy = policy

    @classmethod
    def from_pretrained(cls, path: str | Path, config: VLMConfig) -> BCAgent:
        """BC with the policy saved in `path` (a checkpoint's `best/`), e.g. a probe's scratch model."""
        return cls(VLMPolicy.from_pretrained(path, config=config))

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        start = time.perf_counter()
        context = Context(obs["goal_image"], obs["image"], list(history), list(obs["colors"]))
        proposal = self.policy.propose([context], width=1)[0]
        action = proposal.actions[0]
        return action, {
            "proposed": action, "final": action, "reflected": False,
            "log_prob": proposal.log_probs[0], "seconds": {"propose": time.perf_counter() - start},
        }
