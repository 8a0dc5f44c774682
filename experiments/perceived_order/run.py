"""Probe: does the vision stage's perception head tell which insertions the env refuses, as the validity model cannot?

The validity model reads no order: at 0.5 it accepts 76 of the 119 insertions refused for the
order at tuning closed-loop states (experiments/validity_gate). The vision stage's head reads the
goal's dependency pairs (77 % on held-out boards) and the current placements (94 %);
`Perception.accept_probabilities_by_order` turns them into the probability that the env accepts an
insertion. On the planner's K first actions at the post-trained policy's closed-loop states (its
top proposal executed, memory off), as experiments/validity_gate takes them, this probe scores
every insertion with both models, per threshold: the refused insertions each passes (by reason:
the order, or another) and the accepted ones it passes. The rule that sets
`validity.insert_threshold`: the threshold of the highest balanced accuracy on `--split tuning`.

    python experiments/perceived_order/run.py [--split tuning] [--tasks 30] [--head gate_perception|vision]
        [--results ROOT] [--out FILE.json]
"""

import argparse
from collections import Counter

import numpy as np
import torch

from vgmr.config import load_config
from vgmr.env import parse_action
from vgmr.env.rules import transition
from vgmr.evaluation.imagination import first_action_batches
from vgmr.models.store import CheckpointStore
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds

THRESHOLDS = (0.3, 0.5, 0.6, 0.7, 0.8, 0.9)

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--split", default="tuning", choices=("tuning", "heldout"))
parser.add_argument("--tasks", type=int, default=30)
parser.add_argument("--per-task", type=int, default=7)
parser.add_argument("--results", default="results",
                    help="results root: its trained models are read before the shipped ones")
parser.add_argument("--head", default="vision", choices=("gate_perception", "vision"),
                    help="whose perception head: the refusal gate's, or the vision stage's it was trained further from")
parser.add_argument("--out")
args = parser.parse_args()
torch.set_num_threads(1)

cfg = load_config("default")
store = CheckpointStore(cfg, args.results)
policy = store.load_policy("posttrain")
validity, perception = store.load_validity().eval(), store.load_perception(args.head)

rows = []
for batch in first_action_batches(policy, load_seeds(args.split)[:args.tasks], cfg, args.per_task,
                                  cfg.planner.num_paths):
    task, state = batch.step.obs["task"], batch.step.obs["state"]
    inserts = [parse_action(action).verb == "insert" for action in batch.actions]
    actions = [action for action, insert in zip(batch.actions, inserts) if insert]
    if not actions:
        continue
    images, goals = batch.images[inserts], batch.goals[inserts]  # (insertions, H, W, 3) each
    for action, p_validity, p_perception in zip(actions, validity.accept_probabilities(images, goals, actions),
                                                perception.accept_probabilities_by_order(images, goals, actions)):
        error = transition(task, state, parse_action(action))[1]
        why = ("accepted" if error is None else
               "order" if "must go in after" in error or "blocks" in error else "other")
        rows.append({"why": why, "validity": float(p_validity), "perception": float(p_perception)})

counts = Counter(row["why"] for row in rows)
print(f"{len(rows)} insertions among the first actions at {args.split} closed-loop states ({dict(counts)})")
sweep = []
for model in ("validity", "perception"):
    for threshold in THRESHOLDS:
        passed = {why: sum(row[model] >= threshold for row in rows if row["why"] == why) for why in counts}
        refused = counts["order"] + counts["other"]
        refused_passed = (passed.get("order", 0) + passed.get("other", 0)) / max(refused, 1)
        accepted_stopped = 1 - passed.get("accepted", 0) / max(counts["accepted"], 1)
        sweep.append({"model": model, "threshold": threshold, **{f"{why}_passed": n for why, n in passed.items()},
                      "balanced_accuracy": 1 - (refused_passed + accepted_stopped) / 2})
        print(f"{model:10s} at {threshold}: refused for the order passed {passed.get('order', 0)}/{counts['order']}, "
              f"refused otherwise {passed.get('other', 0)}/{counts['other']}, accepted passed "
              f"{passed.get('accepted', 0)}/{counts['accepted']}, "
              f"balanced accuracy {sweep[-1]['balanced_accuracy']:.1%}")
best = max((row for row in sweep if row["model"] == "perception"), key=lambda row: row["balanced_accuracy"])
print(f"perception: highest balanced accuracy at threshold {best['threshold']}")
if args.out:
    write_json_atomic(args.out, run_info(cfg, split=args.split, tasks=args.tasks, per_task=args.per_task,
                                         head=args.head,
                                         counts=dict(counts), sweep=sweep, best_threshold=best["threshold"],
                                         mean_probabilities={m: float(np.mean([r[m] for r in rows]))
                                                             for m in ("validity", "perception")}))
