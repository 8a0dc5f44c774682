"""Probe: does the policy continue the search's paths at imagined images as at true ones, once taught on them?

The reflect prompt reads the K plans and their Δd, not the imagined images: what the futures give
reflection is the plans the search proposes at them. `vgmr validate` counts how often the policy's
next action at an imagined image is the one it proposes at the true image of the same state:
39.1 % behind the paper planner's gate. This probe takes N reflect rows of ROOT's rollouts (the
pre-trained learner's search plans at its own states), imagines each plan's first H - 1 steps with
the shipped dynamics (behind the gate when `--set dynamics__gate_refusals=true` says so), and
fine-tunes the shipped post-trained policy on propose examples at every depth: the imagined image
after the plan's first actions, with them appended to the history, answered with the expert's action
at the true state there; beside each, the same example at the true image, and `--reflect-rows` of the
rollouts' reflect rows, so that the reflect prompt keeps what post-training taught it (without them,
one epoch on propose examples alone made the answers follow the feedback less). The policy is written to
ROOT's posttrain checkpoint, where `vgmr validate --results ROOT` and `vgmr eval --results ROOT`
read it.

    python experiments/policy_imagined/run.py --results ROOT [--rows 2000] [--reflect-rows 8000] [--epochs 1] \
        [--lr 1e-4] [--set dynamics__gate_refusals=true --set validity__insert_threshold=0.95 \
        --set validity__order_pick_ups=true]
"""

import argparse
import json
import time

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Subset

from vgmr.config import TrainConfig, load_config, parse_override
from vgmr.data import ImageDataset
from vgmr.env import Expert, State, Task
from vgmr.env.rules import next_state
from vgmr.evaluation.validation import imagine_plans
from vgmr.models import Context, SimDynamics
from vgmr.training.pipeline import Pipeline
from vgmr.training.policy import PolicyExamples, train_policy

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--results", required=True, help="results root whose rollouts stage wrote the reflect rows; "
                                                     "the fine-tuned policy goes to its posttrain checkpoint")
parser.add_argument("--rows", type=int, default=2000, help="reflect rows (search plans) to imagine")
parser.add_argument("--reflect-rows", type=int, default=8000, help="the rollouts' reflect rows trained beside them")
parser.add_argument("--epochs", type=int, default=1, help="fine-tuning epochs")
parser.add_argument("--lr", type=float, default=1e-4, help="fine-tuning learning rate (cosine schedule)")
parser.add_argument("--set", action="append", default=[], metavar="SECTION__FIELD=VALUE",
                    help="configuration override, repeatable (e.g. dynamics__gate_refusals=true)")
args = parser.parse_args()
torch.set_num_threads(2)

cfg = load_config("default", **dict(parse_override(item) for item in args.set))
pipeline = Pipeline(cfg, args.results)
source = ImageDataset(pipeline.data_dir("rollouts") / "reflect", "reflect",
                      columns=["task", "state", "goal_image", "image", "history", "plan"])
chosen = np.random.default_rng(cfg.seed).permutation(len(source))[:args.rows]
rows = [source[int(i)] for i in chosen]

# The imagined and the true image after each plan's first `depth` actions, depth 1 .. H - 1: the images the
# search proposes the plan's next action at.
start, dynamics = time.perf_counter(), pipeline.load_dynamics()
goals = np.stack([row["goal_image"] for row in rows])  # (N, H, W, 3): the refusal gate reads them
frames = np.stack([row["image"] for row in rows])  # (N, H, W, 3)
tasks = [Task.from_json(row["task"]) for row in rows]
states = [State.from_dict(json.loads(row["state"])) for row in rows]
after = []  # (row, depth, imagined image, true state)
generator = torch.Generator().manual_seed(cfg.seed)
for depth in range(1, max(len(row["plan"]) for row in rows)):
    active = [i for i, row in enumerate(rows) if depth < len(row["plan"])]
    with torch.no_grad():
        frames[active] = imagine_plans(dynamics, frames[active], [[rows[i]["plan"][depth - 1]] for i in active],
                                       batch_size=64, goal_images=goals[active], generator=generator)
    for i in active:
        states[i] = next_state(tasks[i], states[i], rows[i]["plan"][depth - 1])
        after.append((i, depth, frames[i].copy(), states[i]))
after.sort(key=lambda item: rows[item[0]]["task"])  # one simulator per task
sim, examples = SimDynamics(image_size=cfg.env.image_size), []
for i, depth, imagined, state in after:
    task, row = tasks[i], rows[i]
    sim.bind(task)
    history, answer = [*row["history"], *row["plan"][:depth]], Expert(task).act(state)
    examples += [(Context(row["goal_image"], image, history, list(task.colors)), answer)
                 for image in (imagined, sim.render([state])[0])]
sim.env.close()
print(f"{len(examples)} examples (half at imagined images) in {time.perf_counter() - start:.0f} s", flush=True)

config = TrainConfig(lr=args.lr, schedule="cosine", warmup_steps=20, max_epochs=args.epochs, patience=1,
                     batch_size=cfg.train_posttrain.batch_size)
reflect = PolicyExamples(pipeline.data_dir("rollouts") / "reflect", "reflect")
replayed = Subset(reflect, np.random.default_rng(cfg.seed + 1).permutation(len(reflect))[:args.reflect_rows].tolist())
result = train_policy(pipeline.load_policy("posttrain"), ConcatDataset([examples, replayed]), config,
                      pipeline.checkpoint("posttrain"), seed=cfg.seed, run_config=cfg,
                      fingerprint=f"policy_imagined-{args.rows}-{args.reflect_rows}-{args.epochs}-{args.lr}-{args.set}")
print(result)
