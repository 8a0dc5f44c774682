"""Probe: does pre-training on the demonstrations with every unblocking row
repeated help the behaviour-cloned policy take out blocking pieces, and solve more tasks?

Trains the `default` VLM exactly as the pretrain stage does (same config, data, describe rows
and seed) but with each demo row whose state needs an unblocking move (7.1 % of them) repeated
`--repeat` times in total, into a scratch checkpoint directory (the default checkpoints are
untouched). Then reports proposal accuracy on the held-out expert states (as `vgmr validate`)
and evaluates it as `bc` on the tuning tasks. The repeated rows can fall in the validation
split too, so its validation loss is not comparable with the stage's.

    python experiments/oversample_unblocking/run.py --repeat 4
"""

import argparse
import json
from functools import partial
from pathlib import Path

from torch.utils.data import ConcatDataset, Subset

from vgmr.agents import BCAgent
from vgmr.config import load_config
from vgmr.data import read_dataset
from vgmr.env import Expert, State, Task
from vgmr.evaluation.accuracy import decision_kind, proposal_accuracy
from vgmr.evaluation.harness import evaluate
from vgmr.models import VLMPolicy
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import Pipeline, fingerprint
from vgmr.training.policy import PolicyExamples, train_policy


def unblocking_rows(demos: Path) -> list[int]:
    rows = read_dataset(demos, "demos", columns=["task", "state"], as_pandas=True)
    experts = {}
    kinds = [decision_kind(experts.setdefault(t, Expert(Task.from_json(t))), State.from_dict(json.loads(s)))
             for t, s in zip(rows["task"], rows["state"])]
    return [i for i, kind in enumerate(kinds) if kind == "unblock"]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=4)
    parser.add_argument("--out", default="results/default/probes/oversample_unblocking")
    args = parser.parse_args()
    cfg = load_config("default")
    pipeline = Pipeline(cfg)
    demos = pipeline.data_dir("demos") / "demos"
    unblock = unblocking_rows(demos)
    base = pipeline.policy_examples([(demos, "demos")])
    dataset = ConcatDataset([base, *[Subset(PolicyExamples(demos, "demos"), unblock)] * (args.repeat - 1)])
    out = Path(args.out)
    checkpoint = Path("results/default/checkpoints/probe_oversample_unblocking")
    key = fingerprint("probe_oversample_unblocking", args.repeat, pipeline.model_fingerprint("pretrain"))
    result = train_policy(VLMPolicy(cfg.vlm, seed=cfg.seed), dataset, cfg.train_policy, checkpoint, key,
                          seed=cfg.seed, run_config=cfg)
    heldout = load_seeds("heldout")
    metrics = {}
    for name, path in (("pretrain", pipeline.checkpoint("pretrain") / "best"), ("oversampled", checkpoint / "best")):
        metrics[name] = proposal_accuracy(VLMPolicy.from_pretrained(path, config=cfg.vlm), heldout, 1,
                                          cfg.env.level, cfg.env.image_size)
        evaluate(partial(BCAgent.from_pretrained, path, cfg.vlm), "bc", "none", load_seeds("seeds/tuning.txt"), 1,
                 out / f"bc_{name}.csv", cfg.env, processes=2)
    write_json_atomic(out / "metrics.json", run_info(cfg, repeat=args.repeat, unblocking_rows=len(unblock),
                                                     rows=len(dataset), fit=str(result), accuracy=metrics))
    print(json.dumps(metrics, indent=1))


if __name__ == "__main__":
    main()
