"""Seconds per step of each stage (propose, trigger, imagine, critic, decode), per method.

The shipped `default` models, the first steps of a few tuning tasks (train seeds that no
model trained on), one thread. Every method runs the same tasks and steps in one process,
one after another, so that their stages compare under the same load:

    python experiments/step_stages/run.py [--methods ours_always_reflect,reflectvlm] [--dynamics diffusion]
        [--tasks 2] [--steps 6]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import torch

from vgmr.agents.catalogue import build_agent
from vgmr.config import load_config
from vgmr.env import AssemblyEnv, generate_task
from vgmr.models.store import CheckpointStore
from vgmr.seeds import load_seeds


def stage_seconds(method: str, dynamics: str, store: CheckpointStore, seeds: list[int],
                  steps: int) -> tuple[int, float, Counter]:
    """(steps taken, wall seconds, seconds per stage) of `method` over the first `steps` of each task."""
    agent = build_agent(method, dynamics, store)
    stages, wall, taken = Counter(), 0.0, 0
    for seed in seeds:
        task = generate_task(seed)
        env = AssemblyEnv(task, config=store.config.env)
        obs, _ = env.reset(seed=seed)
        history: list[str] = []
        for _ in range(steps):
            start = time.perf_counter()
            action, info = agent.act({**obs, "colors": list(task.colors), "task": task, "state": env.get_state()},
                                     list(history))
            wall += time.perf_counter() - start
            taken += 1
            stages.update(info.get("seconds", {}))
            obs, _, done, _, _ = env.step(action)
            history.append(action)
            if done:
                break
        env.close()
    return taken, wall, stages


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
        taken, wall, stages = stage_seconds(method, args.dynamics, store, seeds, args.steps)
        per_stage = ", ".join(f"{name} {seconds / taken:.3f}" for name, seconds in stages.items())
        print(f"{method} ({args.dynamics}): {taken} steps, {wall / taken:.3f} s per step ({per_stage})", flush=True)


if __name__ == "__main__":
    main()
