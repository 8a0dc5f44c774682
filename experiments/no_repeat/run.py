"""Probe: how much of BC's closed-loop failure is the loop of one invalid action?

Failed BC episodes end with the policy repeating an action that the env refused (median 46 of
50 steps invalid): the images do not change and the prompt's history does not say the action
failed, so the deterministic policy meets the same decision again. This diagnostic agent is BC
that, right after an action left the image unchanged, takes its best other proposal (of 4)
instead of repeating it. It is not a method of the paper; it measures what the loop costs.
Evaluated like `bc` on the 100 tuning tasks (configuration 0, 50 steps) for the `default`
pre-trained policy and for the one pre-trained from the vision stage's tower.

    python experiments/no_repeat/run.py
"""

import time
from functools import partial
from pathlib import Path

import numpy as np

from vgmr.config import load_config
from vgmr.evaluation.harness import evaluate
from vgmr.models import Context, VLMPolicy
from vgmr.seeds import load_seeds

OUT = Path("results/default/probes/no_repeat")
POLICIES = {"pretrain": "results/default/checkpoints/pretrain/best",
            "tower_stage": "results/default/checkpoints/probe_tower_stage/best"}


class NoRepeatBC:
    """BC's top proposal, except an action that just left the image unchanged is not repeated."""

    def __init__(self, policy: VLMPolicy):
        self.policy = policy
        self._last: tuple[np.ndarray, str] | None = None

    def act(self, obs, history):
        start = time.perf_counter()
        context = Context(obs["goal_image"], obs["image"], list(history), list(obs["colors"]))
        proposal = self.policy.propose([context], width=4)[0]
        refused = (self._last is not None and history and history[-1] == self._last[1]
                   and np.array_equal(self._last[0], obs["image"]))
        action = next((a for a in proposal.actions if not (refused and a == self._last[1])), proposal.actions[0])
        self._last = (obs["image"], action)
        return action, {"proposed": proposal.actions[0], "final": action, "reflected": False,
                        "seconds": {"propose": time.perf_counter() - start}}


def make_agent(path: str, config) -> NoRepeatBC:
    return NoRepeatBC(VLMPolicy.from_pretrained(path, config=config))


def main() -> None:
    cfg = load_config("default")
    for name, path in POLICIES.items():
        evaluate(partial(make_agent, path, cfg.vlm), "bc_no_repeat", "none", load_seeds("seeds/tuning.txt"), 1,
                 OUT / f"{name}.csv", cfg.env, processes=2)


if __name__ == "__main__":
    main()
