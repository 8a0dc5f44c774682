"""Probe: does a change to the VLM's configuration let the pre-trained policy see
which pieces block, and solve more tasks?

Pre-trains the VLM exactly as the pretrain stage does (same data, describe rows, schedule and
seed) but with the `--set` overrides of `load_config` (for instance `vlm__patch_size=12`: 64
image tokens per image instead of 36), into a scratch checkpoint directory (the default
checkpoints are untouched). Then reports proposal accuracy on the held-out expert states (as
`vgmr validate`) and evaluates both it and the `default` pre-trained policy as `bc` on the
tuning tasks. `--tower DIR` starts the pre-training from a vision tower saved there
(a `CLIPVisionModel` directory, as the vision stage writes one).

    python experiments/pretrain_variant/run.py --name patch12 --set vlm__patch_size=12
"""

import argparse
import json
from functools import partial
from pathlib import Path

from vgmr.agents import BCAgent
from vgmr.config import load_config, parse_override
from vgmr.evaluation.accuracy import proposal_accuracy
from vgmr.evaluation.harness import evaluate
from vgmr.models import VLMPolicy
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import Pipeline, fingerprint
from vgmr.training.policy import train_policy


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--name", required=True, help="names the checkpoint and the output folder")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION__FIELD=VALUE")
    parser.add_argument("--tower", default="", help="a vision tower to start from (CLIPVisionModel directory)")
    args = parser.parse_args()
    overrides = dict(parse_override(item) for item in args.set)
    default, cfg = load_config("default"), load_config("default", **overrides)
    pipeline = Pipeline(default)
    out = Path(f"results/default/probes/{args.name}")
    checkpoint = Path(f"results/default/checkpoints/probe_{args.name}")
    key = fingerprint("probe_pretrain_variant", overrides, args.tower, pipeline.model_fingerprint("pretrain"))
    dataset = pipeline.policy_examples([(pipeline.data_dir("demos") / "demos", "demos")])
    policy = VLMPolicy(cfg.vlm, seed=cfg.seed)
    if args.tower:
        policy.load_vision_tower(args.tower)
    result = train_policy(policy, dataset, cfg.train_policy, checkpoint, key,
                          seed=cfg.seed, run_config=cfg)
    heldout, metrics = load_seeds("heldout"), {}
    for name, path, vlm in (("pretrain", pipeline.checkpoint("pretrain") / "best", default.vlm),
                            (args.name, checkpoint / "best", cfg.vlm)):
        metrics[name] = proposal_accuracy(VLMPolicy.from_pretrained(path, config=vlm), heldout, 1,
                                          cfg.env.level, cfg.env.image_size)
        evaluate(partial(BCAgent.from_pretrained, path, vlm), "bc", "none", load_seeds("seeds/tuning.txt"), 1,
                 out / f"bc_{name}.csv", cfg.env, processes=2)
    record = run_info(cfg, overrides=overrides, tower=args.tower, rows=len(dataset), fit=str(result), accuracy=metrics)
    write_json_atomic(out / "metrics.json", record)
    print(json.dumps(metrics, indent=1))


if __name__ == "__main__":
    main()
