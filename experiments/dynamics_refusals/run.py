"""Probe: do the dynamics draw refusals as no change once trained on them, and accepted actions better?

The UNet alone draws 62 % of the refused first actions of the planner's paths as a change, and the
actions the env accepts at 27 dB, which the critic reads worse than true frames (`experiments/perfect_gate`).
In the data the dynamics learnt from, refusals are rare: 227 of the 6,823 rows of the learner's rollouts.
This probe fine-tunes the trained dynamics on those rollouts (the paper trains its dynamics further
on the policy's own data) with refusals made common: beside each row, with probability
`--refused-rate`, a row of the same image, an action the env refuses there (an insertion when one is
refused) and the same image as the next frame, which is what the env shows. The fine-tuned dynamics
go where `experiments/perfect_gate/run.py --results ROOT` reads them. With `--changed-weight W` the
pixels an action changes weigh W in the loss (`dynamics.changed_weight`): three steps ahead the UNet
draws 22 % of the pieces a plan moves where it puts them (`experiments/imagined_boards`).

    python experiments/dynamics_refusals/run.py --results ROOT [--refused-rate 0.3] [--changed-weight 1]
        [--epochs 1] [--lr 1e-4]
"""

import argparse
import dataclasses
import json

import numpy as np

from vgmr.config import TrainConfig, load_config
from vgmr.data import ImageDataset
from vgmr.env import State, Task
from vgmr.models.dynamics import ACTIONS, DiffusionDynamics
from vgmr.models.validity import action_validity
from vgmr.training.components import DYNAMICS_COLUMNS, DynamicsObjective, stack_rows
from vgmr.training.loop import fit
from vgmr.training.pipeline import Pipeline

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--results", required=True,
                    help="scratch results root: its rollouts stage wrote the dynamics rows; the dynamics go there")
parser.add_argument("--refused-rate", type=float, default=0.3, help="share of rows given a refused twin")
parser.add_argument("--changed-weight", type=float, default=1.0, help="loss weight of the changed pixels (>= 1)")
parser.add_argument("--epochs", type=int, default=1, help="fine-tuning epochs")
parser.add_argument("--lr", type=float, default=1e-4, help="fine-tuning learning rate (cosine schedule)")
args = parser.parse_args()
if not 0 <= args.refused_rate <= 1:
    parser.error(f"--refused-rate {args.refused_rate}; allowed: 0 to 1")

# float32 weights to train
cfg = load_config("default", dynamics__dtype="float32", dynamics__changed_weight=args.changed_weight)
pipeline = Pipeline(cfg, args.results)
source = ImageDataset(pipeline.data_dir("rollouts") / "dynamics", "dynamics",
                      columns=[*DYNAMICS_COLUMNS, "task", "state"])
rng = np.random.default_rng(cfg.seed)
rows, twins = [], []
for index in range(len(source)):
    row = source[index]
    rows.append({key: row[key] for key in DYNAMICS_COLUMNS})
    if rng.random() >= args.refused_rate:
        continue
    accepted, scored = action_validity(Task.from_json(row["task"]), State.from_dict(json.loads(row["state"])))
    refused = [ACTIONS[i] for i in np.flatnonzero(scored & ~accepted)]
    insertions = [action for action in refused if action.startswith("insert")]
    if refused:
        action = str(rng.choice(insertions or refused))
        twins.append({"image": row["image"], "action": action, "next_image": row["image"]})
print(f"{len(rows)} rollout rows, {len(twins)} refused twins", flush=True)

dynamics = pipeline.load_dynamics(gate=False)  # the shipped dynamics, until this probe has trained some in ROOT
dynamics.config = dataclasses.replace(dynamics.config, changed_weight=args.changed_weight)


def load(path):
    dynamics.unet.load_state_dict(DiffusionDynamics.from_pretrained(path, device=dynamics.device).unet.state_dict())


config = TrainConfig(lr=args.lr, schedule="cosine", max_epochs=args.epochs, batch_size=cfg.train_dynamics.batch_size)
result = fit(DynamicsObjective(dynamics, cfg.seed), rows + twins, config, pipeline.checkpoint("dynamics"), stack_rows,
             fingerprint=f"refusals-{args.refused_rate}-{args.changed_weight}-{args.epochs}-{args.lr}",
             save=dynamics.save_pretrained, load=load, seed=cfg.seed, run_config=cfg)
print(result)
