"""Probe: does a stage trained in bfloat16 (`train_*.precision`) learn what it learns in float32?

Trains the dynamics and the VLM (on pre-training's propose examples) from the same initial
weights, on the same batches of the first `--rows` stored rows of the expert demos, for one
epoch in float32 and one in bfloat16, into scratch checkpoints. For each it reports the seconds
of the epoch and the validation loss of the trained weights computed in float32 on the same
held-out rows, so that the two precisions are compared on one scale. The demos' data must be
there (`vgmr train demos --results RESULTS`).

    python experiments/bf16_training/run.py [--results results] [--rows 4800] [--out FILE]
"""

import argparse
import json
from dataclasses import replace
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Subset

from vgmr.config import load_config
from vgmr.models import DiffusionDynamics, VLMPolicy
from vgmr.provenance import run_info, write_json_atomic
from vgmr.training.components import DYNAMICS_COLUMNS, DynamicsObjective, image_rows, stack_rows
from vgmr.training.loop import evaluate_loss, fit, read_metrics, split_indices
from vgmr.training.policy import PolicyExamples, PolicyObjective

PRECISIONS = ("float32", "bfloat16")


def compare(name, make, dataset, train_config, scratch: Path, seed: int) -> dict:
    """{precision: seconds, steps and float32 validation loss} of one epoch of `make()`'s model on `dataset`."""
    results = {}
    for precision in PRECISIONS:
        model, objective, collate, load = make()  # the same seed: the same initial weights
        config = replace(train_config, precision=precision, max_epochs=1, checkpoint_every=0)
        out = scratch / f"{name}_{precision}"
        fit(objective, dataset, config, out, collate, fingerprint=f"bf16_probe/{name}/{precision}/{len(dataset)}",
            save=model.save_pretrained, load=load, seed=seed)
        _, val = split_indices(len(dataset), config.val_fraction, seed)  # the split `fit` validated on
        loader = DataLoader(Subset(dataset, val), config.batch_size, collate_fn=collate)
        with torch.no_grad():
            val_loss = evaluate_loss(objective, loader)  # float32: no autocast here
        epoch = read_metrics(out / "metrics.csv")[-1]
        steps = (len(dataset) - len(val)) // config.batch_size
        results[precision] = {"seconds": epoch["seconds"], "steps": steps,
                              "seconds_a_step": round(epoch["seconds"] / max(steps, 1), 3),
                              "val_loss_float32": val_loss, "val_loss_in_training": epoch["val_loss"]}
        print(f"{name} {precision}: {json.dumps(results[precision])}", flush=True)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="results", help="the results root holding default/data/demos")
    parser.add_argument("--rows", type=int, default=4800, help="stored rows of each kind to train on")
    parser.add_argument("--out", default="results/default/probes/bf16_training/compare.json")
    args = parser.parse_args()
    cfg = load_config("default")
    demos = Path(args.results) / "default" / "data" / "demos"
    scratch = Path(args.results) / "default" / "checkpoints" / "probe_bf16_training"

    def dynamics():
        model = DiffusionDynamics(cfg.dynamics, seed=cfg.seed)

        def load(path):
            model.unet.load_state_dict(DiffusionDynamics.from_pretrained(path).unet.state_dict())
        return model, DynamicsObjective(model, cfg.seed), stack_rows, load

    def policy():
        model = VLMPolicy(cfg.vlm, seed=cfg.seed)

        def collate(items):
            contexts, answers = zip(*items)
            return model.build_inputs(list(contexts), list(answers))

        def load(path):
            model.model.load_state_dict(VLMPolicy.from_pretrained(path).model.state_dict())
        return model, PolicyObjective(model), collate, load

    torch.manual_seed(cfg.seed)
    rows = {"dynamics": image_rows([demos / "dynamics"], "dynamics", DYNAMICS_COLUMNS),
            "pretrain": PolicyExamples(demos / "demos", "demos")}
    report = {}
    for name, make, train_config in (("dynamics", dynamics, cfg.train_dynamics),
                                     ("pretrain", policy, replace(cfg.train_policy, warmup_steps=20))):
        subset = Subset(rows[name], range(min(args.rows, len(rows[name]))))
        report[name] = compare(name, make, subset, train_config, scratch, cfg.seed)
    write_json_atomic(args.out, run_info(cfg, rows=args.rows, results=report))
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
