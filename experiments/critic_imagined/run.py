"""Probe: does a critic fine-tuned on imagined futures rank the planner's imagined paths better?

The critic learns Δd on true futures I_{t+H}; the planner reads it on futures the dynamics
imagine. This probe takes N critic rows of the learner's rollouts (its own plans at its own
states, with their true Δd), imagines each plan's future with the trained dynamics, and
fine-tunes the trained critic on those imagined futures beside the same rows' true futures.
The fine-tuned critic is written where `offline_reflection/run.py --critic DIR` reads it. With
`--set dynamics__gate_refusals=true` the futures are imagined behind the refusal gate, as the
planner imagines them then.

    python experiments/critic_imagined/run.py [--rows 4000] [--epochs 3] [--out DIR] [--results ROOT] \
        [--set dynamics__num_inference_steps=1]
"""

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from vgmr.config import TrainConfig, load_config, parse_override
from vgmr.data import ImageDataset
from vgmr.evaluation.validation import imagine_plans
from vgmr.models import Critic
from vgmr.training.components import CRITIC_COLUMNS, CriticObjective, stack_rows
from vgmr.training.loop import fit
from vgmr.training.pipeline import Pipeline

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--rows", type=int, default=4000, help="rollout critic rows to imagine")
parser.add_argument("--epochs", type=int, default=3, help="fine-tuning epochs")
parser.add_argument("--lr", type=float, default=3e-4, help="fine-tuning learning rate (cosine schedule)")
parser.add_argument("--out", default="results/default/checkpoints/probe_critic_imagined",
                    help="where the imagined futures and the fine-tuned critic go (not committed)")
parser.add_argument("--results", default="results", help="results root whose rollouts stage wrote the critic rows")
parser.add_argument("--set", action="append", default=[], metavar="SECTION__FIELD=VALUE",
                    help="configuration override, repeatable (e.g. dynamics__num_inference_steps=1)")
args = parser.parse_args()

cfg = load_config("default", **dict(parse_override(item) for item in args.set))
pipeline = Pipeline(cfg, args.results)
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
source = ImageDataset(pipeline.data_dir("rollouts") / "critic", "critic", columns=list(CRITIC_COLUMNS))
chosen = np.random.default_rng(cfg.seed).permutation(len(source))[:args.rows]
rows = [source[int(i)] for i in chosen]

futures_file = out / f"imagined_{args.rows}.npz"  # kept, so that a second fine-tuning skips the imagining
if futures_file.exists():
    imagined = np.load(futures_file)["images"]
else:
    start, goals = time.perf_counter(), np.stack([row["goal_image"] for row in rows])  # the refusal gate reads goals
    imagined = imagine_plans(pipeline.load_dynamics(), np.stack([row["image"] for row in rows]),
                             [row["plan"] for row in rows], batch_size=64, goal_images=goals,
                             generator=torch.Generator().manual_seed(cfg.seed))
    print(f"imagined in {time.perf_counter() - start:.0f} s", flush=True)
    np.savez(futures_file, images=imagined)

# Each row twice: with its imagined future and with its true one, so the critic keeps reading both.
examples = [{**row, "future_image": future} for row, future in zip(rows, imagined)] + rows
critic = pipeline.load_critic()  # the trained (or shipped) critic


def load(path: Path) -> None:
    critic.load_state_dict(Critic.from_pretrained(path, device=critic.device).state_dict())


config = TrainConfig(lr=args.lr, schedule="cosine", max_epochs=args.epochs, batch_size=cfg.train_critic.batch_size)
result = fit(CriticObjective(critic), examples, config, out / "critic", stack_rows,
             fingerprint=f"{args.rows}-{args.epochs}-{args.lr}-{args.set}", save=critic.save_pretrained, load=load,
             seed=cfg.seed, run_config=cfg)
print(result)
