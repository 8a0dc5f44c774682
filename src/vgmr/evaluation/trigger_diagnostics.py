"""The early-exit trigger on the post-trained policy's own closed-loop states, labelled by the simulator.

The states are those of `vgmr.evaluation.imagination.policy_steps` (the policy's top proposal
executed, the episode memory off). At each, the proposal the planner reads is the top of `propose`
at width max(K, W), as `ValueGuidedAgent` asks for it, and the simulator labels it twice: optimal
(one step closer to the goal, `one_step_advantage == 1`) and equal to the expert's action (several
actions can be optimal, so the second is the stricter label). The trigger's confidence p is scored
against each label:

- the base rate, and the BCE of the trigger beside that of a constant predictor at the base rate
  (a trigger that learnt nothing scores about the constant's);
- the AUROC of p, beside that of the proposal's own log-probability;
- a reliability curve: per bin of p, the mean p and the observed share of positives (95 % Wilson);
- per threshold t, the reflect rate (the share of states with p < t, which reflect) and the share of
  the non-optimal proposals that p < t sends to reflection (95 % Wilson intervals).

Pure functions on arrays (`auroc`, `bce`, `reliability`, `threshold_table`, `score_report`), the
labelled states of one task (`proposal_states`), and one entry that takes a policy and a trigger
(`trigger_closed_loop`); `table` turns its result into lines to print.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import rankdata

from vgmr.config import Config
from vgmr.env import Expert
from vgmr.evaluation.accuracy import ExpertStep
from vgmr.evaluation.harness import one_step_advantage
from vgmr.evaluation.imagination import policy_steps
from vgmr.evaluation.summary import wilson_interval
from vgmr.models import Context, Trigger, VLMPolicy

THRESHOLDS = tuple(round(t, 2) for t in np.arange(0.1, 0.96, 0.05))
"""the thresholds `threshold_table` reports by default"""
LABELS = ("optimal", "equals_expert")
"""what a proposal is scored against: one step closer to the goal, or the expert's own action"""


def auroc(scores: Sequence[float], labels: Sequence[int]) -> float:
    """Area under the ROC curve: the probability that a random positive scores above a random
    negative, ties counting a half (Mann-Whitney U / (n_pos n_neg)); NaN when a class is absent."""
    scores, labels = np.asarray(scores, dtype=np.float64), np.asarray(labels).astype(bool)
    positives, negatives = int(labels.sum()), int((~labels).sum())
    if not positives or not negatives:
        return float("nan")
    ranks = rankdata(scores)  # average ranks: tied scores share theirs
    return float((ranks[labels].sum() - positives * (positives + 1) / 2) / (positives * negatives))


def bce(probs: Sequence[float], labels: Sequence[int], eps: float = 1e-6) -> float:
    """Mean binary cross-entropy (natural log) of probabilities against 0/1 labels."""
    p = np.clip(np.asarray(probs, dtype=np.float64), eps, 1 - eps)
    y = np.asarray(labels, dtype=np.float64)
    return float(-(y * np.log(p) + (1 - y) * np.log(1 - p)).mean())


def constant_bce(labels: Sequence[int]) -> float:
    """The BCE of predicting the base rate everywhere: the entropy of the labels, the floor of a
    predictor that knows nothing about the states."""
    labels = np.asarray(labels)
    return bce(np.full(len(labels), labels.mean()), labels)


def _rate(successes: int, n: int) -> dict[str, float]:
    low, high = wilson_interval(successes, n) if n else (float("nan"), float("nan"))
    return {"rate": successes / n if n else float("nan"), "ci_low": low, "ci_high": high, "n": n}


def reliability(probs: Sequence[float], labels: Sequence[int], bins: int = 10) -> list[dict[str, float]]:
    """Per equal-width bin of p over [0, 1] (empty ones left out): its range, the mean p, and the
    observed share of positives with its 95 % Wilson interval."""
    p, y = np.asarray(probs, dtype=np.float64), np.asarray(labels).astype(int)
    index = np.minimum((p * bins).astype(int), bins - 1)
    rows = []
    for b in range(bins):
        inside = index == b
        if inside.any():
            rows.append({"low": b / bins, "high": (b + 1) / bins, "mean_confidence": float(p[inside].mean()),
                         **{f"observed_{k}": v for k, v in _rate(int(y[inside].sum()), int(inside.sum())).items()}})
    return rows


def threshold_table(probs: Sequence[float], labels: Sequence[int],
                    thresholds: Sequence[float] = THRESHOLDS) -> list[dict[str, Any]]:
    """Per threshold t: the reflect rate (share of states with p < t: they reflect, the others exit
    early), the share of the negatives (non-optimal proposals) and of the positives sent to
    reflection, each with its 95 % Wilson interval."""
    p, y = np.asarray(probs, dtype=np.float64), np.asarray(labels).astype(bool)
    rows = []
    for t in thresholds:
        reflect = p < t
        rows.append({"threshold": float(t), "reflect": _rate(int(reflect.sum()), len(p)),
                     "negatives_reflected": _rate(int((reflect & ~y).sum()), int((~y).sum())),
                     "positives_reflected": _rate(int((reflect & y).sum()), int(y.sum()))})
    return rows


def score_report(probs: Sequence[float], labels: Sequence[int], thresholds: Sequence[float] = THRESHOLDS,
                 bins: int = 10) -> dict[str, Any]:
    """Everything the module reports of confidences `probs` against `labels`."""
    labels = np.asarray(labels).astype(int)
    return {"n": len(labels), "base_rate": float(labels.mean()) if len(labels) else float("nan"),
            "bce": bce(probs, labels), "bce_constant": constant_bce(labels), "auroc": auroc(probs, labels),
            "reliability": reliability(probs, labels, bins), "thresholds": threshold_table(probs, labels, thresholds)}


def proposal_row(policy: VLMPolicy, step: ExpertStep, seed: int, width: int) -> dict[str, Any]:
    """The proposal the planner reads at `step` (the top of `width` candidates, proposed for one context
    as the agent proposes), its labels and what a trigger can read of it: `hidden` (the last hidden
    state, (D,) float32) and `log_probs` (of the candidates, best first)."""
    obs, task, state = step.obs, step.obs["task"], step.obs["state"]
    context = Context(obs["goal_image"], obs["image"], step.history, obs["colors"])
    proposal = policy.propose([context], width=width)[0]
    proposed = proposal.actions[0]
    hidden = policy.hidden_state([context], [proposed])[0].cpu().numpy()  # (D,)
    advantage = one_step_advantage(task, Expert(task), state, proposed)
    return {"task_seed": seed, "step": len(step.history), "proposal": proposed, "expert_action": step.action,
            "decision": step.kind, "advantage": int(advantage), "optimal": int(advantage == 1),
            "equals_expert": int(proposed == step.action), "hidden": hidden.astype(np.float32),
            "log_probs": [float(v) for v in proposal.log_probs]}


def proposal_states(policy: VLMPolicy, seed: int, config: Config, per_task: int) -> list[dict[str, Any]]:
    """`proposal_rows` at each of at most `per_task` closed-loop states of the policy on task `seed`
    (`policy_steps`)."""
    return proposal_rows(policy, policy_steps(policy, seed, config, per_task), seed, config)


def proposal_rows(policy: VLMPolicy, steps: Sequence[ExpertStep], seed: int, config: Config) -> list[dict[str, Any]]:
    """`proposal_row` at each of `steps` of task `seed`, with the width the planner proposes at (max(K, W))."""
    width = max(config.planner.num_paths, config.planner.beam_width)
    return [proposal_row(policy, step, seed, width) for step in steps]


def collect_trigger_states(policy: VLMPolicy, seeds: Sequence[int], config: Config, out_dir: str | Path,
                           params: dict[str, Any], max_shards: int | None = None) -> dict[str, Any] | None:
    """Every closed-loop state of `policy` on each of `seeds` (`proposal_states`, configuration 0) as
    rows of the "trigger" dataset kind under `out_dir`, sharded by `data.shard_size` tasks and resumable
    like the other collections (`params`: what the rows depend on, the policy's fingerprint among them); the
    manifest, or None when `max_shards` new shards stopped it early (a later call resumes)."""
    from vgmr.data.shards import collect_shards

    def collect_task(seed: int) -> dict[str, list[dict[str, Any]]]:
        rows = proposal_states(policy, seed, config, config.env.max_steps + 1)
        return {"trigger": [{**{k: v for k, v in row.items() if k != "optimal"}, "label": row["optimal"],
                             "config": 0, "hidden": row["hidden"].tolist()} for row in rows]}

    return collect_shards(out_dir, params, list(seeds), config.data.shard_size, ["trigger"], collect_task,
                          "trigger states", max_shards=max_shards)


def read_trigger_states(source: str | Path) -> list[dict[str, Any]]:
    """The rows of a stored "trigger" dataset (`collect_trigger_states`) as `proposal_states` gives them."""
    from vgmr.data import read_dataset

    rows = read_dataset(source, "trigger").to_pylist()
    for row in rows:
        row["optimal"] = row.pop("label")
        row["hidden"] = np.asarray(row["hidden"], dtype=np.float32)
    return rows


def trigger_confidences(trigger: Trigger, rows: Sequence[dict[str, Any]]) -> np.ndarray:
    """The trigger's p at each of `proposal_states`' rows, (N,), from what its inputs read."""
    if not rows:
        return np.zeros(0)
    hidden = torch.as_tensor(np.stack([row["hidden"] for row in rows]))  # (N, D)
    features = trigger.features(hidden, [row["log_probs"] for row in rows])  # (N, F)
    return trigger.predict(features).cpu().numpy().astype(np.float64)


def diagnose(rows: Sequence[dict[str, Any]], confidences: np.ndarray,
             thresholds: Sequence[float] = THRESHOLDS) -> dict[str, Any]:
    """`score_report` of the trigger's `confidences` against each of `LABELS`, and the AUROC of the
    proposal's own log-probability (the simplest confidence there is) beside it."""
    log_prob = [row["log_probs"][0] for row in rows]
    result: dict[str, Any] = {"states": len(rows), "tasks": len({row["task_seed"] for row in rows})}
    for label in LABELS:
        y = [row[label] for row in rows]
        result[label] = {**score_report(confidences, y, thresholds), "auroc_log_prob": auroc(log_prob, y)}
    return result


def trigger_closed_loop(policy: VLMPolicy, trigger: Trigger, config: Config, seeds: Sequence[int],
                        per_task: int, thresholds: Sequence[float] = THRESHOLDS) -> dict[str, Any]:
    """`diagnose` of `trigger` on the closed-loop states of `policy` on `seeds` (configuration 0,
    `per_task` states a task at most), the trigger's threshold named beside it."""
    from vgmr.progress import tqdm

    rows = [row for seed in tqdm(seeds, desc="trigger diagnostics", unit="task")
            for row in proposal_states(policy, seed, config, per_task)]
    return trigger_report(trigger, rows, thresholds)


def trigger_report(trigger: Trigger, rows: Sequence[dict[str, Any]],
                   thresholds: Sequence[float] = THRESHOLDS) -> dict[str, Any]:
    """`diagnose` of `trigger` on `proposal_rows`' rows, the trigger's threshold and inputs named beside it."""
    return {"threshold": trigger.config.threshold, "inputs": trigger.config.inputs,
            **diagnose(rows, trigger_confidences(trigger, rows), thresholds)}


def table(metrics: dict[str, Any]) -> list[str]:
    """`trigger_closed_loop`'s result as lines to print."""
    lines = [f"trigger on {metrics['states']} closed-loop states of {metrics['tasks']} tasks (memory off), "
             f"inputs {metrics['inputs']}, threshold {metrics['threshold']}"]
    for label in LABELS:
        m = metrics[label]
        lines.append(f"  proposal {label.replace('_', ' ')}: base rate {m['base_rate']:.3f}; BCE {m['bce']:.3f} "
                     f"against {m['bce_constant']:.3f} for the base rate; AUROC {m['auroc']:.3f} "
                     f"(the proposal's log-probability: {m['auroc_log_prob']:.3f})")
    optimal = metrics["optimal"]
    lines.append("  reliability (optimal): " + ", ".join(
        f"[{r['low']:.1f}, {r['high']:.1f}) {r['mean_confidence']:.2f} -> {r['observed_rate']:.2f} "
        f"(n {r['observed_n']})"
        for r in optimal["reliability"]))
    lines.append("  threshold | reflect rate | non-optimal proposals reflected | optimal proposals reflected")
    for r in optimal["thresholds"]:
        lines.append(f"  {r['threshold']:.2f} | {r['reflect']['rate']:.1%} | {r['negatives_reflected']['rate']:.1%} | "
                     f"{r['positives_reflected']['rate']:.1%}")
    return lines
