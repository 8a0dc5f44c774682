"""Probe: does a critic that does not read the future rank the planner's imagined paths better?

The critic ranks the K paths 8 points worse on the UNet's imagined futures than on true ones, even
behind a perfect refusal gate (`experiments/perfect_gate`). A critic with `critic.reads_future`
off reads the current image in the future's place: it values the plan from where it starts, so
the imagined future cannot mislead it, and it ranks imagined and true paths alike by construction.
What it may lose is what the true future shows. This probe fine-tunes the trained critic that way
on the learner's rollouts (its own plans at its own states, with their true Δd) and writes it
where `experiments/perfect_gate/run.py --results ROOT` reads it.

    python experiments/critic_without_future/run.py --results ROOT [--epochs 3] [--lr 3e-4]
"""

import argparse
import dataclasses

from vgmr.config import TrainConfig, load_config
from vgmr.data import ImageDataset
from vgmr.models import Critic
from vgmr.training.components import CRITIC_COLUMNS, CriticObjective, stack_rows
from vgmr.training.loop import fit
from vgmr.training.pipeline import Pipeline

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--results", required=True,
                    help="scratch results root: its rollouts stage wrote the critic rows, the critic goes beside them")
parser.add_argument("--epochs", type=int, default=3, help="fine-tuning epochs")
parser.add_argument("--lr", type=float, default=3e-4, help="fine-tuning learning rate (cosine schedule)")
args = parser.parse_args()

cfg = load_config("default", critic__reads_future=False)
pipeline = Pipeline(cfg, args.results)
rows = ImageDataset(pipeline.data_dir("rollouts") / "critic", "critic", columns=list(CRITIC_COLUMNS))
critic = pipeline.load_critic()  # the shipped critic, until this probe has trained one in ROOT
critic.config = dataclasses.replace(critic.config, reads_future=False)
critic.train()


def load(path):
    critic.load_state_dict(Critic.from_pretrained(path, device=critic.device).state_dict())


config = TrainConfig(lr=args.lr, schedule="cosine", max_epochs=args.epochs, batch_size=cfg.train_critic.batch_size)
result = fit(CriticObjective(critic), rows, config, pipeline.checkpoint("critic"), stack_rows,
             fingerprint=f"without-future-{args.epochs}-{args.lr}", save=critic.save_pretrained, load=load,
             seed=cfg.seed, run_config=cfg)
print(result)
