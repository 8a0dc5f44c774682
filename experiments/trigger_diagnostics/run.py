"""Why the trigger of 2026-12-16 learns nothing, and which inputs and labels make one that discriminates.

Every number is an AUROC (or a BCE) on the held-out closed-loop states: each state of the post-trained
policy's own episodes on seeds/heldout.txt (its top proposal executed, the episode memory off), the
proposal labelled by the simulator (`vgmr.evaluation.trigger_diagnostics`). The probes train on the
trigger stage's own states (`vgmr train trigger`: closed-loop states of the same policy on train
boards it never trained on, results/default/data/trigger), or, for the "states" hypothesis, on the
expert's trajectories of the first of those boards, the kind of states the old trigger's rollout
rows mostly were. One hypothesis a row:

- labels: "optimal" (one step closer) against "equals the expert's action";
- class balance: eq. 6's positive weight 1 against n_negative / n_positive;
- features: the hidden state, the proposal's log-probability / margin / entropy, both;
- states: closed-loop states against expert-trajectory states;
- the hidden state itself: an L2 logistic regression on it (its strength chosen on a split of the
  train boards by task), and the MLP of the pipeline (`components.train_trigger`) on it.

    python experiments/trigger_diagnostics/run.py [--old DIR] [--expert-tasks 60] [--out DIR] [--figure STEM]

The old trigger's checkpoint (its config predates `trigger.inputs`, so it is read as "hidden") is
`--old`; the trained or shipped one of the store is scored beside it (`trigger.json`, `old_trigger.json`:
`trigger_diagnostics.diagnose`; both in `old_and_new.png`, the store's alone in --figure). Held-out and
expert states are cached under results/default/checkpoints/probe_trigger/ (scratch); the results go to
--out (`hypotheses.json`: every probe).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import tempfile
from pathlib import Path

import numpy as np
import torch

from vgmr.config import TriggerConfig, load_config
from vgmr.evaluation import figures
from vgmr.evaluation.accuracy import expert_steps
from vgmr.evaluation.trigger_diagnostics import (
    auroc,
    bce,
    constant_bce,
    diagnose,
    proposal_row,
    proposal_states,
    read_trigger_states,
    table,
    trigger_confidences,
)
from vgmr.models import Trigger
from vgmr.models.common import load_weights
from vgmr.models.trigger import balanced_positive_weight, confidence_features
from vgmr.provenance import git_revision
from vgmr.seeds import load_seeds
from vgmr.training import components
from vgmr.training.pipeline import Pipeline

SCRATCH = Path("results/default/checkpoints/probe_trigger")


def cached(name: str, make):
    path = SCRATCH / f"{name}.pkl"
    if path.is_file():
        return pickle.loads(path.read_bytes())
    rows = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(rows))
    return rows


def features(rows, inputs: str) -> np.ndarray:
    parts = []
    if "hidden" in inputs:
        parts.append(np.stack([r["hidden"] for r in rows]))
    if "confidence" in inputs:
        parts.append(np.stack([confidence_features(r["log_probs"]) for r in rows]))
    return np.concatenate(parts, axis=1).astype(np.float64)


def logistic(x: np.ndarray, y: np.ndarray, l2: float, weight: float = 1.0) -> tuple[np.ndarray, float, np.ndarray]:
    """L2 logistic regression on standardised x (full batch, L-BFGS); (w, b, (mean, std))."""
    mean, std = x.mean(0), x.std(0) + 1e-6
    xt, yt = torch.tensor((x - mean) / std), torch.tensor(y, dtype=torch.float64)
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.LBFGS([w, b], max_iter=500, line_search_fn="strong_wolfe")
    sample = torch.where(yt > 0.5, weight, 1.0)

    def closure():
        optimizer.zero_grad()
        z = xt @ w + b
        loss = (sample * torch.nn.functional.binary_cross_entropy_with_logits(z, yt, reduction="none")).mean()
        loss = loss + l2 * (w ** 2).sum()
        loss.backward()
        return loss

    optimizer.step(closure)
    return w.detach().numpy(), float(b.detach()), np.stack([mean, std])


def logistic_probs(model, x: np.ndarray) -> np.ndarray:
    w, b, (mean, std) = model
    return 1 / (1 + np.exp(-(((x - mean) / std) @ w + b)))


def probe(train, heldout, inputs: str, label: str, balanced: bool = False) -> dict:
    """The logistic probe on `inputs` for `label`, its L2 chosen on a 1-in-5 split of the train tasks."""
    x, y = features(train, inputs), np.array([r[label] for r in train])
    tasks = np.array([r["task_seed"] for r in train])
    val = tasks % 5 == 0
    weight = balanced_positive_weight(y) if balanced else 1.0
    scores = {}
    for l2 in (1e-4, 1e-3, 1e-2, 1e-1):
        model = logistic(x[~val], y[~val], l2, weight)
        scores[l2] = auroc(logistic_probs(model, x[val]), y[val])
    l2 = max(scores, key=scores.get)
    model = logistic(x, y, l2, weight)
    return scored(logistic_probs(model, features(heldout, inputs)), heldout) | {"l2": l2, "val_auroc": scores[l2]}


def scored(probs: np.ndarray, heldout) -> dict:
    """AUROC against both labels with a 95 % interval resampled by task, and BCE against "optimal"."""
    out = {}
    tasks = np.array([r["task_seed"] for r in heldout])
    for label in ("optimal", "equals_expert"):
        y = np.array([r[label] for r in heldout])
        out[f"auroc_{label}"] = auroc(probs, y)
        out[f"auroc_{label}_ci"] = task_interval(probs, y, tasks)
    y = np.array([r["optimal"] for r in heldout])
    out.update(bce_optimal=bce(probs, y), bce_constant=constant_bce(y))
    return out


def task_interval(probs, labels, tasks, draws: int = 1000, seed: int = 0) -> list[float]:
    """2.5 and 97.5 percentiles of the AUROC over `draws` resamplings of the tasks with replacement."""
    rng = np.random.default_rng(seed)
    unique = np.unique(tasks)
    index = {t: np.flatnonzero(tasks == t) for t in unique}
    values = []
    for _ in range(draws):
        rows = np.concatenate([index[t] for t in rng.choice(unique, len(unique))])
        value = auroc(probs[rows], labels[rows])
        if value == value:
            values.append(value)
    return [float(np.percentile(values, 2.5)), float(np.percentile(values, 97.5))]


def mlp(train, heldout, cfg, **fields) -> dict:
    """The pipeline's trigger (`components.train_trigger`: eq. 6, early stop) with `fields` changed."""
    trigger = Trigger(dataclasses.replace(cfg.trigger, **fields), seed=cfg.seed)
    with tempfile.TemporaryDirectory() as out:
        result = components.train_trigger(trigger, train, cfg.train_trigger, Path(out), "probe", seed=cfg.seed)
    return scored(trigger_confidences(trigger, heldout), heldout) | {"epochs": result.epochs}


def old_trigger(path: Path) -> Trigger:
    stored = json.loads((path / "best" / "vgmr_config.json").read_text())
    trigger = Trigger(TriggerConfig(**{**stored, "inputs": "hidden"}), device="cpu")
    load_weights(trigger, path / "best")
    return trigger.eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--old", default=str(SCRATCH / "old"), help="the old trigger's checkpoint folder")
    parser.add_argument("--expert-tasks", type=int, default=60)
    parser.add_argument("--out", default="results/default/probes/trigger_diagnostics")
    parser.add_argument("--figure", default="figures/fig2b_trigger_diagnostics",
                        help="where the figure of the configuration's trigger goes (PNG + PDF)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = load_config("default")
    pipeline = Pipeline(cfg, "results")
    policy = pipeline.load_policy("posttrain")
    width = max(cfg.planner.num_paths, cfg.planner.beam_width)
    heldout = cached("heldout_states", lambda: [row for seed in load_seeds("heldout")
                                                for row in proposal_states(policy, seed, cfg, cfg.env.max_steps + 1)])
    train = read_trigger_states(pipeline.data_dir("trigger") / "trigger")
    boards = pipeline.trigger_seeds()[: args.expert_tasks]
    expert = cached(f"expert_states_{args.expert_tasks}", lambda: [
        proposal_row(policy, step, seed, width)
        for seed in boards for step in expert_steps([seed], 1, cfg.env.level, cfg.env.image_size)])
    sets = {"heldout": heldout, "train_closed_loop": train, "expert": expert}
    results = {"git_revision": git_revision(), "states": {
        name: {"n": len(rows), "tasks": len({r["task_seed"] for r in rows}),
               "optimal": float(np.mean([r["optimal"] for r in rows])),
               "equals_expert": float(np.mean([r["equals_expert"] for r in rows]))} for name, rows in sets.items()}}
    old = old_trigger(Path(args.old))
    results["old_trigger"] = {name: scored(trigger_confidences(old, rows), rows) for name, rows in sets.items()}
    results["raw"] = {name: scored(np.array([f(r) for r in heldout]), heldout) for name, f in (
        ("log_prob", lambda r: r["log_probs"][0]), ("margin", lambda r: confidence_features(r["log_probs"])[1]),
        ("neg_entropy", lambda r: -confidence_features(r["log_probs"])[2]))}
    results["logistic"] = {
        "hidden_optimal": probe(train, heldout, "hidden", "optimal"),
        "hidden_expert": probe(train, heldout, "hidden", "equals_expert"),
        "hidden_optimal_balanced": probe(train, heldout, "hidden", "optimal", balanced=True),
        "confidence_optimal": probe(train, heldout, "confidence", "optimal"),
        "hidden+confidence_optimal": probe(train, heldout, "hidden+confidence", "optimal"),
        "hidden_optimal_expert_states": probe(expert, heldout, "hidden", "optimal"),
        "hidden_expert_expert_states": probe(expert, heldout, "hidden", "equals_expert"),
        "confidence_optimal_expert_states": probe(expert, heldout, "confidence", "optimal"),
    }
    results["mlp"] = {
        f"{inputs}_{label}_{stop}": mlp(train, heldout, cfg, inputs=inputs, label=label, early_stop=stop)
        for inputs, label, stop in (("hidden", "optimal", "accuracy"), ("hidden", "optimal", "loss"),
                                    ("hidden", "expert", "accuracy"), ("confidence", "optimal", "accuracy"),
                                    ("confidence", "optimal", "loss"), ("hidden+confidence", "optimal", "accuracy"),
                                    ("hidden+confidence", "optimal", "loss"))}
    results["mlp_seeds"] = {seed: mlp(train, heldout, dataclasses.replace(cfg, seed=seed))
                            for seed in (0, 1, 2)}  # the configuration's trigger, three draws
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "hypotheses.json").write_text(json.dumps(results, indent=2) + "\n")
    new = pipeline.load_trigger()  # the trained one, else the shipped one
    reports = {"2026-12-16: rollout rows, hidden state": {
        "threshold": old.config.threshold, "inputs": "hidden", **diagnose(heldout, trigger_confidences(old, heldout))},
        f"{pipeline.store.record('trigger')['git_revision'][:7]}: closed-loop states, {new.config.inputs}": {
        "threshold": new.config.threshold, "inputs": new.config.inputs,
        **diagnose(heldout, trigger_confidences(new, heldout))}}
    for (name, report), stem in zip(reports.items(), ("old_trigger", "trigger")):
        (out / f"{stem}.json").write_text(json.dumps({"name": name, **report}, indent=2) + "\n")
        print(f"{name}:", *table(report), sep="\n")
    figures.save(figures.trigger_diagnostics_figure(reports), out / "old_and_new")
    figures.save(figures.trigger_diagnostics_figure(dict(list(reports.items())[1:])), args.figure)
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
