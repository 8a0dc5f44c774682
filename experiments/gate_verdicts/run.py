"""Probe: which refused first actions does the refusal gate let through, and at which threshold is it best?

`vgmr validate` counts the refused first actions of the planner's paths that the gate lets through
(14.6 % at held-out closed-loop states, the perception head deciding insertions at 0.8). This probe
takes the same actions (the post-trained policy's K best proposals at its closed-loop states, its
top proposal executed, memory off) and has the models of ROOT give their verdicts once. Then:

- insertions: each model's probability that the env accepts them, the validity model's against the
  perception head's (`Perception.accept_probabilities_by_order`), per threshold: the refused
  insertions each passes (by reason: the order, or another) and the accepted ones it passes;
- the gate: its rule (`vgmr.models.validity.gate_verdicts`) at each threshold of the perception head,
  with it deciding insertions alone or pick-ups as well (`validity.order_pick_ups`): the refused actions
  let through, by verb and reason, and the accepted ones stopped.

The rule that sets `validity.insert_threshold` with pick-ups: the highest balanced accuracy of the gate
on `--split tuning`.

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

MODEL_THRESHOLDS = (0.3, 0.5, 0.6, 0.7, 0.8, 0.9)
"""the thresholds at which each model's verdicts on insertions are compared"""
GATE_THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
"""the perception head's thresholds at which the gate's rule is applied"""
ORDER_REFUSALS = ("must go in after", "blocks", "holds it in")
"""what the rules say when they refuse an action for the order the pieces go in"""


def error_shares(passed: np.ndarray, refused: np.ndarray) -> tuple[float, float]:
    """Of the refused actions, the share let through; of the accepted ones, the share stopped."""
    return float(passed[refused].mean()), float(1 - passed[~refused].mean())


def balanced_accuracy(refused_passed: float, accepted_stopped: float) -> float:
    """The mean of the gate's two recalls: refused actions it stops, accepted ones it lets through."""
    return float(1 - (refused_passed + accepted_stopped) / 2)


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

verbs, reasons, p_validity, p_order = [], [], [], []
for batch in first_action_batches(policy, load_seeds(args.split)[:args.tasks], cfg, args.per_task,
                                  cfg.planner.num_paths):
    task, state = batch.step.obs["task"], batch.step.obs["state"]
    p_validity += list(validity.accept_probabilities(batch.images, batch.goals, batch.actions))
    p_order += list(perception.accept_probabilities_by_order(batch.images, batch.goals, batch.actions,
                                                             pick_ups=True))
    for action in batch.actions:
        error = transition(task, state, parse_action(action))[1]
        verbs.append(parse_action(action).verb)
        reasons.append("accepted" if error is None else
                       "order" if any(words in error for words in ORDER_REFUSALS) else "other")
verbs, reasons = np.array(verbs, dtype=object), np.array(reasons, dtype=object)
p_validity, p_order = np.array(p_validity), np.array(p_order)
refused = reasons != "accepted"
print(f"{len(verbs)} first actions at {args.split} closed-loop states, {refused.sum()} refused "
      f"({dict(Counter(f'{verb}, {why}' for verb, why in zip(verbs[refused], reasons[refused])))})")

inserts = verbs == "insert"
insert_reasons = reasons[inserts]
counts = Counter(insert_reasons)
print(f"{inserts.sum()} insertions among them ({dict(counts)})")
model_sweep = []
for model, probabilities in (("validity", p_validity[inserts]), ("perception", p_order[inserts])):
    for threshold in MODEL_THRESHOLDS:
        passes = probabilities >= threshold
        passed = {why: int(passes[insert_reasons == why].sum()) for why in counts}
        refused_passed, accepted_stopped = error_shares(passes, insert_reasons != "accepted")
        model_sweep.append({"model": model, "threshold": threshold, **{f"{why}_passed": n for why, n in passed.items()},
                            "balanced_accuracy": balanced_accuracy(refused_passed, accepted_stopped)})
        print(f"{model:10s} at {threshold}: refused for the order passed {passed.get('order', 0)}/{counts['order']}, "
              f"refused otherwise {passed.get('other', 0)}/{counts['other']}, accepted passed "
              f"{passed.get('accepted', 0)}/{counts['accepted']}, "
              f"balanced accuracy {model_sweep[-1]['balanced_accuracy']:.1%}")
best_model = max((row for row in model_sweep if row["model"] == "perception"), key=lambda row: row["balanced_accuracy"])
print(f"perception on insertions: highest balanced accuracy at threshold {best_model['threshold']}")

by_validity = p_validity >= validity.config.threshold
inserts_alone = np.where(verbs == "pick up", np.nan, p_order)
gate_sweep = []
for pick_ups, probabilities in ((False, inserts_alone), (True, p_order)):
    for threshold in GATE_THRESHOLDS:
        passed = gate_verdicts(by_validity, probabilities, threshold)
        let_through = Counter(f"{verb}, {why}" for verb, why, p in zip(verbs[refused], reasons[refused],
                                                                      passed[refused]) if p)
        refused_passed, accepted_stopped = error_shares(passed, refused)
        gate_sweep.append({"pick_ups": pick_ups, "threshold": threshold, "refused_passed": refused_passed,
                           "accepted_stopped": accepted_stopped, "let_through": dict(let_through),
                           "balanced_accuracy": balanced_accuracy(refused_passed, accepted_stopped)})
        print(f"{'inserts and pick-ups' if pick_ups else 'inserts alone':20s} at {threshold}: refused passed "
              f"{refused_passed:.1%} of {refused.sum()} ({dict(let_through)}), accepted stopped "
              f"{accepted_stopped:.1%} of {(~refused).sum()}, "
              f"balanced accuracy {gate_sweep[-1]['balanced_accuracy']:.1%}")
best = max((row for row in gate_sweep if row["pick_ups"]), key=lambda row: row["balanced_accuracy"])
print(f"the gate with pick-ups: highest balanced accuracy at threshold {best['threshold']}")
if args.out:
    write_json_atomic(args.out, run_info(
        cfg, split=args.split, tasks=args.tasks, per_task=args.per_task, head=args.head, results=args.results,
        actions=len(verbs), refused=int(refused.sum()), sweep=gate_sweep, best_threshold=best["threshold"],
        insertions={"counts": dict(counts), "sweep": model_sweep, "best_threshold": best_model["threshold"],
                    "mean_probabilities": {"validity": float(p_validity[inserts].mean()),
                                           "perception": float(p_order[inserts].mean())}}))
