"""Seconds per step of each stage (propose, trigger, imagine, critic, decode), per method.

The shipped `default` models, the first steps of a few tuning tasks (train seeds that no
model trained on), one thread. Every method runs the same tasks and steps in one process,
one after another, so that their stages compare under the same load:

    python experiments/step_stages/run.py [--methods ours_always_reflect,reflectvlm] [--dynamics diffusion]
        [--tasks 2] [--steps 6]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import Counter

import torch

from vgmr.agents.catalogue import build_agent
from vgmr.config import load_config
from vgmr.env import generate_task
from vgmr.evaluation.harness import run_episode
from vgmr.models.store import CheckpointStore
from vgmr.seeds import load_seeds


class _Timed:
    """An agent that adds up the seconds of each stage its `act` reports, and the wall time."""

    def __init__(self, agent):
        self.agent, self.stages, self.wall, self.steps = agent, Counter(), 0.0, 0

    def act(self, obs, history):
        start = time.perf_counter()
        action, info = self.agent.act(obs, history)
        self.wall, self.steps = self.wall + time.perf_counter() - start, self.steps + 1
        self.stages.update(info.get("seconds", {}))
        return action, info


def stage_seconds(method: str, dynamics: str, store: CheckpointStore, seeds: list[int], steps: int) -> _Timed:
    """`method` over the first `steps` of each task, by the evaluation's own episode loop."""
    timed = _Timed(build_agent(method, dynamics, store))
    for seed in seeds:
        run_episode(timed, generate_task(seed), dataclasses.replace(store.config.env, max_steps=steps))
    return timed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", default="ours_always_reflect,reflectvlm")
    parser.add_argument("--dynamics", default="diffusion")
    parser.add_argument("--tasks", type=int, default=2, help="the first N tuning seeds")
    parser.add_argument("--steps", type=int, default=6, help="steps per task at most")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = load_config("default")
    store = CheckpointStore(config, "results")
    seeds = load_seeds("tuning")[: args.tasks]
    for method in args.methods.split(","):
        timed = stage_seconds(method, args.dynamics, store, seeds, args.steps)
        per_stage = ", ".join(f"{name} {seconds / timed.steps:.3f}" for name, seconds in timed.stages.items())
        print(f"{method} ({args.dynamics}): {timed.steps} steps, {timed.wall / timed.steps:.3f} s per step "
              f"({per_stage})", flush=True)


if __name__ == "__main__":
    main()
