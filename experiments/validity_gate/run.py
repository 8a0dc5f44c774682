"""Probe: where the validity model's verdicts go wrong, and the gate threshold chosen on tuning tasks.

On the post-trained policy's closed-loop states (its top proposal executed, memory off) of the
first `--tasks` tasks of a split, it scores the planner's K first actions with the validity
model and labels each with the rules' verdict and, when refused, the reason. Printed: per reason,
how many refused actions the model accepts; and per threshold, the share of refused actions it
accepts and of accepted ones it refuses. The rule that sets `validity.threshold`: the threshold of
the highest balanced accuracy (the mean of the two recalls) on `--split tuning`.

    python experiments/validity_gate/run.py [--split tuning] [--tasks 30] [--validity DIR] [--out FILE.json]
"""

import argparse
from collections import Counter

import numpy as np
import torch

from vgmr.config import load_config
from vgmr.env import parse_action
from vgmr.env.rules import transition
from vgmr.evaluation.imagination import first_action_batches
from vgmr.models import ValidityModel
from vgmr.models.store import CheckpointStore
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds

REASONS = (("lying", "lying down"), ("must go in after", "a predecessor is out"),
           ("blocks", "a successor is in"), ("holds it", "a successor holds it in"),
           ("already holds", "the hand is full"), ("not in the hand", "not in the hand"),
           ("already upright", "already upright"))


def reason(error: str) -> str:
    return next((name for key, name in REASONS if key in error), error)


parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--split", default="tuning", choices=("tuning", "heldout"))
parser.add_argument("--tasks", type=int, default=30)
parser.add_argument("--per-task", type=int, default=7)
parser.add_argument("--validity", help="a directory written by ValidityModel.save_pretrained (default: the store's)")
parser.add_argument("--out")
args = parser.parse_args()
torch.set_num_threads(1)

cfg = load_config("default")
store = CheckpointStore(cfg, "results")
policy = store.load_policy("posttrain")
validity = (ValidityModel.from_pretrained(args.validity) if args.validity else store.load_validity()).eval()
scores, accepted, reasons = [], [], []
for batch in first_action_batches(policy, load_seeds(args.split)[:args.tasks], cfg, args.per_task,
                                  cfg.planner.num_paths):
    task, state = batch.step.obs["task"], batch.step.obs["state"]
    scores += validity.accept_probabilities(batch.images, batch.goals, batch.actions).tolist()
    errors = [transition(task, state, parse_action(action))[1] for action in batch.actions]
    accepted += [error is None for error in errors]
    reasons += ["accepted" if error is None else reason(error) for error in errors]
scores, accepted = np.array(scores), np.array(accepted)

by_reason = Counter()
for score, why in zip(scores, reasons):
    by_reason[(why, bool(score >= 0.5))] += 1
print(f"{len(scores)} first actions at {args.split} closed-loop states ({accepted.sum()} accepted by the env)")
print("reason | refused | of them accepted by the model at 0.5")
for why in sorted({w for w, _ in by_reason if w != "accepted"}):
    print(f"{why} | {by_reason[(why, True)] + by_reason[(why, False)]} | {by_reason[(why, True)]}")
sweep = []
for threshold in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9):
    says = scores >= threshold
    refused_passed = float(says[~accepted].mean()) if (~accepted).any() else float("nan")
    accepted_stopped = float((~says[accepted]).mean()) if accepted.any() else float("nan")
    sweep.append({"threshold": threshold, "refused_accepted": refused_passed, "accepted_refused": accepted_stopped,
                  "balanced_accuracy": 1 - (refused_passed + accepted_stopped) / 2})
    print(f"threshold {threshold:.1f}: refused it accepts {refused_passed:.1%}, accepted it refuses "
          f"{accepted_stopped:.1%}, balanced accuracy {sweep[-1]['balanced_accuracy']:.1%}")
best = max(sweep, key=lambda row: row["balanced_accuracy"])
print(f"highest balanced accuracy at threshold {best['threshold']}")
if args.out:
    write_json_atomic(args.out, run_info(cfg, split=args.split, tasks=args.tasks, per_task=args.per_task,
                                         validity=args.validity, n_actions=len(scores),
                                         by_reason={f"{w}/{'accepted' if a else 'refused'}": n
                                                    for (w, a), n in by_reason.items()},
                                         sweep=sweep, best_threshold=best["threshold"]))
