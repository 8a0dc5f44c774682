"""Two ways to make a step of `ours` cheaper, in closed loop on tuning tasks, before either goes into the planner.

- `unrefused`: when the image already refused the policy's top action, the proposal is its best
  candidate the image did not refuse, and the trigger reads that one. The planner today never
  exits early on a refused proposal: it reflects.
- `--remember-imagined`: a pair (image, action) the dynamics imagined earlier in the episode gets
  the same imagined image back instead of a new sample. Failing episodes come back to the same
  boards and search the same pairs again. It applies to `reflectvlm` as well, so that the time
  of the two compares fairly. Diffusion dynamics only (simulator futures cost no UNet).

Episodes go to a CSV in the evaluation's format (resumable), to be paired with `vgmr compare`
against the runs in `results/default/tuning/`. The shipped `default` models, one thread:

    python experiments/gate_variants/run.py --method ours --variant unrefused \
        --task-seeds results/default/tuning/2026-12-17_refused-actions/tasks50.txt --out OUT.csv
    python experiments/gate_variants/run.py --method reflectvlm --remember-imagined --task-seeds ... --out OUT.csv
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from vgmr.agents.catalogue import build_agent
from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.config import load_config
from vgmr.evaluation.harness import evaluate
from vgmr.models.store import CheckpointStore
from vgmr.planner.observed import image_key
from vgmr.seeds import load_seeds


class _ProposeUnrefused(ValueGuidedAgent):
    """The proposal is the best candidate this image has not refused, so that the trigger gates it."""

    def _propose(self, obs, context):
        _, proposal, refused = super()._propose(obs, context)
        return proposal.actions[0], proposal, refused


class _RememberImagined:
    """`dynamics`, except that a pair (image, action) imagined before in the episode is answered as before."""

    def __init__(self, dynamics):
        self.dynamics, self.imagined = dynamics, {}

    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None) -> np.ndarray:
        keys = [(image_key(image), action) for image, action in zip(images, actions)]
        new = [i for i, key in enumerate(keys) if key not in self.imagined]
        if new:
            fresh = self.dynamics.imagine(images[new], [actions[i] for i in new], generator=generator)
            self.imagined.update((keys[i], image) for i, image in zip(new, fresh))
        return np.stack([self.imagined[key] for key in keys])  # (B, H, W, 3)


class _EpisodeMemory:
    """An agent whose dynamics remember what they imagined until the next episode starts."""

    def __init__(self, agent):
        self.agent, self.remembering = agent, _RememberImagined(agent.dynamics)
        agent.dynamics = self.remembering

    def act(self, obs, history):
        if not history:
            self.remembering.imagined = {}
        return self.agent.act(obs, history)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--method", choices=["ours", "reflectvlm"], default="ours")
    parser.add_argument("--variant", choices=["planner", "unrefused"], default="planner",
                        help="planner: the gate as the planner has it (ours only)")
    parser.add_argument("--remember-imagined", action="store_true")
    parser.add_argument("--task-seeds", required=True, help="a file of task seeds, one per line")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    if args.variant == "unrefused" and args.method != "ours":
        parser.error(f"--variant unrefused is a gate of ours; --method {args.method} has no trigger")
    torch.set_num_threads(1)
    config = load_config("default")
    store = CheckpointStore(config, "results")

    def make_agent():
        agent = build_agent(args.method, "diffusion", store)
        if args.variant == "unrefused":
            agent = _ProposeUnrefused(agent.policy, agent.dynamics, agent.config, agent.critic, agent.trigger)
        return _EpisodeMemory(agent) if args.remember_imagined else agent

    name = args.method + (f"_{args.variant}" if args.variant != "planner" else "") + (
        "_remembered" if args.remember_imagined else "")
    evaluate(make_agent, name, "diffusion", load_seeds(args.task_seeds), 1, args.out, config.env)


if __name__ == "__main__":
    main()
