"""Probe: which refused first actions does the refusal gate let through, and at which threshold is it best?

`vgmr validate` counts the refused first actions of the planner's paths that the gate lets through
(14.6 % at held-out closed-loop states, the perception head deciding insertions at 0.8). This probe
takes the same actions (the post-trained policy's K best proposals at its closed-loop states, its
top proposal executed, memory off), has the models of ROOT give their verdicts once, and applies the
gate's rule (`vgmr.models.validity.gate_verdicts`) at each threshold of the perception head, with
it deciding insertions alone or pick-ups as well (`validity.order_pick_ups`): the refused actions
let through, by verb and reason, and the accepted ones stopped. The rule that sets
`validity.insert_threshold` with pick-ups: the highest balanced accuracy on `--split tuning`.

    python experiments/gate_verdicts/run.py [--split tuning] [--tasks 30] [--head gate_perception|vision]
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
from vgmr.models.validity import gate_verdicts
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds

THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)

parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
parser.add_argument("--split", default="tuning", choices=("tuning", "heldout"))
parser.add_argument("--tasks", type=int, default=30)
parser.add_argument("--per-task", type=int, default=7)
parser.add_argument("--results", default="results",
                    help="results root: its trained models are read before the shipped ones")
parser.add_argument("--head", default="gate_perception", choices=("gate_perception", "vision"),
                    help="whose perception head: the refusal gate's, or the vision stage's it was trained further from")
parser.add_argument("--out")
args = parser.parse_args()
torch.set_num_threads(2)

cfg = load_config("default")
store = CheckpointStore(cfg, args.results)
policy = store.load_policy("posttrain")
validity, perception = store.load_validity().eval(), store.load_perception(args.head)

verbs, reasons, refused, by_validity, by_order = [], [], [], [], []
for batch in first_action_batches(policy, load_seeds(args.split)[:args.tasks], cfg, args.per_task,
                                  cfg.planner.num_paths):
    task, state = batch.step.obs["task"], batch.step.obs["state"]
    by_validity += list(validity.accepts(batch.images, batch.goals, batch.actions))
    by_order += list(perception.accept_probabilities_by_order(batch.images, batch.goals, batch.actions,
                                                              pick_ups=True))
    for action in batch.actions:
        error = transition(task, state, parse_action(action))[1]
        verbs.append(parse_action(action).verb)
        refused.append(error is not None)
        reasons.append("accepted" if error is None else
                       "order" if any(word in error for word in ("must go in after", "blocks", "holds it in"))
                       else "other")
verbs, reasons = np.array(verbs, dtype=object), np.array(reasons, dtype=object)
refused, by_validity, by_order = np.array(refused), np.array(by_validity), np.array(by_order)
inserts_alone = np.where(verbs == "pick up", np.nan, by_order)
print(f"{len(verbs)} first actions at {args.split} closed-loop states, {refused.sum()} refused "
      f"({dict(Counter(f'{verb}, {why}' for verb, why in zip(verbs[refused], reasons[refused])))})")
sweep = []
for pick_ups, probabilities in ((False, inserts_alone), (True, by_order)):
    for threshold in THRESHOLDS:
        passed = gate_verdicts(by_validity, probabilities, threshold)
        let_through = Counter(f"{verb}, {why}" for verb, why, p in zip(verbs[refused], reasons[refused],
                                                                      passed[refused]) if p)
        refused_passed, accepted_stopped = passed[refused].mean(), 1 - passed[~refused].mean()
        sweep.append({"pick_ups": pick_ups, "threshold": threshold, "refused_passed": float(refused_passed),
                      "accepted_stopped": float(accepted_stopped), "let_through": dict(let_through),
                      "balanced_accuracy": float(1 - (refused_passed + accepted_stopped) / 2)})
        print(f"{'inserts and pick-ups' if pick_ups else 'inserts alone':20s} at {threshold}: refused passed "
              f"{refused_passed:.1%} of {refused.sum()} ({dict(let_through)}), accepted stopped "
              f"{accepted_stopped:.1%} of {(~refused).sum()}, balanced accuracy {sweep[-1]['balanced_accuracy']:.1%}")
best = max((row for row in sweep if row["pick_ups"]), key=lambda row: row["balanced_accuracy"])
print(f"with pick-ups: highest balanced accuracy at threshold {best['threshold']}")
if args.out:
    write_json_atomic(args.out, run_info(cfg, split=args.split, tasks=args.tasks, per_task=args.per_task,
                                         head=args.head,
                                         results=args.results, actions=len(verbs), refused=int(refused.sum()),
                                         sweep=sweep, best_threshold=best["threshold"]))
