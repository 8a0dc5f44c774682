"""Probe: does reflection fix or break proposals, with which value and which futures?

`vgmr validate` measures this among every model's metrics, so it needs every stage trained.
This probe needs only what it reads: the post-trained policy, and the critic and the dynamics
when asked for. On the expert states of held-out (or tuning) tasks it measures the proposal's accuracy, the
reflection table `reflection_<value>_<dynamics>` for each value x dynamics asked for (reflection
forced on) and, with the oracle on simulated futures, the reflect prompt's response to feedback
+H, 0, -H (`feedback_sensitivity`).

    python experiments/offline_reflection/run.py [--values oracle,critic] [--dynamics sim,diffusion] \
        [--states 100] [--split heldout|tuning] [--set planner__tie_margin=0.5] [--critic DIR] [--out FILE.json]
"""

import argparse
import dataclasses
import json
import time

from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.config import load_config, parse_override
from vgmr.evaluation.accuracy import feedback_sensitivity, proposal_accuracy, reflection_accuracy
from vgmr.models import Critic
from vgmr.models.dynamics import SimDynamics
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import Pipeline


def names(text: str, allowed: tuple[str, ...]) -> list[str]:
    chosen = [name.strip() for name in text.split(",") if name.strip()]
    wrong = [name for name in chosen if name not in allowed]
    if wrong or not chosen:
        raise SystemExit(f"{text!r}: allowed: {', '.join(allowed)} (comma-separated)")
    return chosen


parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--values", default="oracle", help="oracle and / or critic, comma-separated")
parser.add_argument("--dynamics", default="sim", help="sim and / or diffusion, comma-separated")
parser.add_argument("--states", type=int, default=100, help="expert states at most")
parser.add_argument("--split", default="heldout", choices=("heldout", "tuning"),
                    help="whose tasks' expert states: seeds/heldout.txt, or seeds/tuning.txt to choose settings on")
parser.add_argument("--set", action="append", default=[], metavar="SECTION__FIELD=VALUE",
                    help="configuration override, repeatable (e.g. planner__tie_margin=0.5)")
parser.add_argument("--critic", help="a directory written by Critic.save_pretrained "
                                      "(default: the pipeline's trained or shipped critic)")
parser.add_argument("--out", help="write the metrics here as JSON, with the config and revision")
args = parser.parse_args()
values, dynamics_names = names(args.values, ("oracle", "critic")), names(args.dynamics, ("sim", "diffusion"))

cfg = load_config("default", **dict(parse_override(item) for item in args.set))
pipeline = Pipeline(cfg, "results")  # each model trained under results/default/, else shipped
policy = pipeline.load_policy("posttrain")
critic = None
if "critic" in values:
    critic = Critic.from_pretrained(args.critic) if args.critic else pipeline.load_critic()
seeds = load_seeds(args.split)
where = dict(seeds=seeds, n_configs=1, level=cfg.env.level, image_size=cfg.env.image_size, max_states=args.states)
start = time.perf_counter()
metrics = {"proposal_posttrain": proposal_accuracy(policy, seeds, 1, cfg.env.level, cfg.env.image_size)}
for dynamics_name in dynamics_names:
    dynamics = SimDynamics(image_size=cfg.env.image_size) if dynamics_name == "sim" else pipeline.load_dynamics()
    for value in values:
        agent = ValueGuidedAgent(policy, dynamics, dataclasses.replace(cfg.planner, value=value, use_trigger=False),
                                 critic=critic)
        metrics[f"reflection_{value}_{dynamics_name}"] = reflection_accuracy(agent, **where)
        if (value, dynamics_name) == ("oracle", "sim"):
            metrics["feedback_sensitivity"] = feedback_sensitivity(agent, **where)
        print(f"{value} x {dynamics_name}: {time.perf_counter() - start:.0f} s", flush=True)
print(json.dumps(metrics, indent=1), f"\n{time.perf_counter() - start:.0f} s")
if args.out:
    record = run_info(cfg, metrics=metrics, states=args.states, split=args.split, overrides=args.set,
                      critic=args.critic)
    write_json_atomic(args.out, record)
