"""Probe: does reflection with the oracle value on simulated futures fix or break proposals?

`vgmr validate` measures this among every model's metrics, so it needs every stage trained.
This probe needs only the post-trained policy: its proposal accuracy on the held-out expert
states, the reflection table with the true Δd on simulated futures (`reflection_oracle_sim`)
and the reflect prompt's response to feedback +H, 0, -H (`feedback_sensitivity`).

    python experiments/offline_reflection/run.py [--states 100] [--out FILE.json]
"""

import argparse
import dataclasses
import json
import time

from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.config import load_config
from vgmr.evaluation.accuracy import feedback_sensitivity, proposal_accuracy, reflection_accuracy
from vgmr.models.dynamics import SimDynamics
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import Pipeline

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--states", type=int, default=100, help="held-out expert states at most")
parser.add_argument("--out", help="write the metrics here as JSON, with the config and revision")
args = parser.parse_args()

cfg = load_config("default")
policy = Pipeline(cfg, "results").load_policy("posttrain")  # trained, else shipped
seeds = load_seeds("heldout")
where = dict(seeds=seeds, n_configs=1, level=cfg.env.level, image_size=cfg.env.image_size, max_states=args.states)
start = time.perf_counter()
agent = ValueGuidedAgent(policy, SimDynamics(image_size=cfg.env.image_size),
                         dataclasses.replace(cfg.planner, value="oracle", use_trigger=False))
metrics = {"proposal_posttrain": proposal_accuracy(policy, seeds, 1, cfg.env.level, cfg.env.image_size),
           "reflection_oracle_sim": reflection_accuracy(agent, **where),
           "feedback_sensitivity": feedback_sensitivity(agent, **where)}
print(json.dumps(metrics, indent=1), f"\n{time.perf_counter() - start:.0f} s")
if args.out:
    write_json_atomic(args.out, run_info(cfg, metrics=metrics, states=args.states))
