"""Why `ours` reflects: each step's exit gate, and what other thresholds would do on the same steps.

A step of `ours` reflects when its proposal is never confident (the image refused it, or the
episode already tried it there: `info["never_confident"]`) or when the trigger's confidence
falls below `trigger.threshold`. This runs `ours` with the shipped `default` models over whole
episodes of the first tuning tasks (train seeds no model trained on), one thread, and prints:

- the share of steps of each kind, and the seconds of a reflecting step and of an early exit;
- for each threshold, the share of these same steps that would reflect, and the seconds per
  step that share implies. The trajectories would change with the threshold, so this is what
  the gate allows on these steps, not a closed-loop result (`vgmr eval --set trigger__threshold=T`
  is that).

    python experiments/trigger_gate/run.py [--dynamics diffusion] [--tasks 10] [--thresholds 0,0.3,0.5,0.7]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np
import torch

from vgmr.agents.catalogue import build_agent
from vgmr.config import load_config
from vgmr.env import generate_task
from vgmr.evaluation.harness import run_episode
from vgmr.models.store import CheckpointStore
from vgmr.seeds import load_seeds


class _GateRecorder:
    """An agent that keeps, per step, the gate's verdict, whether it reflected, and the wall time."""

    def __init__(self, agent):
        self.agent, self.steps = agent, []

    def act(self, obs, history):
        start = time.perf_counter()
        action, info = self.agent.act(obs, history)
        self.steps.append({"gate": info.get("never_confident", "trigger"), "confidence": info.get("confidence"),
                           "reflected": bool(info.get("reflected")), "seconds": time.perf_counter() - start})
        return action, info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dynamics", default="diffusion")
    parser.add_argument("--tasks", type=int, default=10, help="the first N tuning seeds")
    parser.add_argument("--thresholds", default="0,0.2,0.3,0.4,0.5,0.6,0.7")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = load_config("default")
    store = CheckpointStore(config, "results")
    recorder = _GateRecorder(build_agent("ours", args.dynamics, store))
    solved = 0
    for seed in load_seeds("tuning")[: args.tasks]:
        solved += run_episode(recorder, generate_task(seed), config.env)["success"]
    steps = recorder.steps
    n = len(steps)
    kinds = Counter(step["gate"] for step in steps)
    reflecting = np.mean([s["seconds"] for s in steps if s["reflected"]])  # seconds of a reflecting step
    exiting = np.mean([s["seconds"] for s in steps if not s["reflected"]])  # of an early exit
    reflected = sum(s["reflected"] for s in steps)
    print(f"ours ({args.dynamics}), threshold {config.trigger.threshold}: {args.tasks} tasks, {solved} solved, "
          f"{n} steps, {reflected / n:.2f} reflected")
    print("steps whose proposal is never confident: " + ", ".join(
        f"{kind} {count / n:.2f}" for kind, count in kinds.items() if kind != "trigger")
        + f"; read by the trigger: {kinds['trigger'] / n:.2f}")
    print(f"seconds: a reflecting step {reflecting:.3f}, an early exit {exiting:.3f}")
    confidences = np.array([s["confidence"] for s in steps if s["gate"] == "trigger"])
    forced = n - len(confidences)
    print("| threshold | reflect share on these steps | implied s / step |")
    print("|---|---|---|")
    for threshold in (float(t) for t in args.thresholds.split(",")):
        share = (forced + int((confidences < threshold).sum())) / n
        implied = share * reflecting + (1 - share) * exiting
        print(f"| {threshold:g} | {share:.2f} | {implied:.3f} |")


if __name__ == "__main__":
    main()
