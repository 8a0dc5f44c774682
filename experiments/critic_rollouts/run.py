"""Probe: the trained critic fine-tuned on the learner's rollouts in a variant, for the planner's imagined paths.

On the UNet's imagined futures the critic ranks the K paths 8-10 points worse than on true ones, even
behind a perfect refusal gate (`experiments/perfect_gate`). This probe fine-tunes the trained critic on
the rollouts' critic rows (the learner's own plans at its own states, with their true Δd) in one of
two variants and writes it where `experiments/perfect_gate/run.py --results ROOT` reads it:

- `--without-future`: `critic.reads_future` off. The critic reads the current image in the future's
  place, values the plan from where it starts, and ranks imagined and true paths alike by construction.
- `--blur SIGMA`: half the rows' true futures blurred by a Gaussian of a width drawn up to SIGMA pixels.
  A true future blurred to the imagined futures' PSNR is misread as much as an imagined one
  (`experiments/critic_degraded`); a critic taught on blurred futures may read the UNet's.

    python experiments/critic_rollouts/run.py --results ROOT (--without-future | --blur 2.5) [--epochs 3]
"""

import argparse
import dataclasses

import numpy as np

from vgmr.config import TrainConfig, load_config
from vgmr.data import ImageDataset
from vgmr.models import Critic
from vgmr.training.augment import gaussian_blur
from vgmr.training.components import CRITIC_COLUMNS, CriticObjective, stack_rows
from vgmr.training.loop import fit
from vgmr.training.pipeline import Pipeline

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--results", required=True,
                    help="scratch results root: its rollouts stage wrote the critic rows, the critic goes beside them")
variant = parser.add_mutually_exclusive_group(required=True)
variant.add_argument("--without-future", action="store_true", help="critic.reads_future off")
variant.add_argument("--blur", type=float, metavar="SIGMA", help="the widest blur of a future, in pixels (> 0)")
parser.add_argument("--epochs", type=int, default=3, help="fine-tuning epochs")
parser.add_argument("--lr", type=float, default=3e-4, help="fine-tuning learning rate (cosine schedule)")
args = parser.parse_args()
if args.blur is not None and args.blur <= 0:
    parser.error(f"--blur {args.blur}; allowed: a width > 0 pixels")

cfg = load_config("default", critic__reads_future=not args.without_future)
pipeline = Pipeline(cfg, args.results)
rows = ImageDataset(pipeline.data_dir("rollouts") / "critic", "critic", columns=list(CRITIC_COLUMNS))
critic = pipeline.load_critic()  # the shipped critic, until this probe has trained one in ROOT
critic.config = dataclasses.replace(critic.config, reads_future=cfg.critic.reads_future)
critic.train()
blur_widths = np.random.default_rng(cfg.seed)


def collate(batch: list[dict]) -> dict:
    stacked = stack_rows(batch)
    if args.blur:
        for i in np.flatnonzero(blur_widths.random(len(batch)) < 0.5):  # half the futures stay sharp
            sigma = blur_widths.uniform(0.5, max(args.blur, 0.5))
            stacked["future_image"][i] = gaussian_blur(stacked["future_image"][i:i + 1], sigma)[0]
    return stacked


def load(path):
    critic.load_state_dict(Critic.from_pretrained(path, device=critic.device).state_dict())


variant_name = "without-future" if args.without_future else f"blur-{args.blur}"
config = TrainConfig(lr=args.lr, schedule="cosine", max_epochs=args.epochs, batch_size=cfg.train_critic.batch_size)
result = fit(CriticObjective(critic), rows, config, pipeline.checkpoint("critic"), collate,
             fingerprint=f"{variant_name}-{args.epochs}-{args.lr}", save=critic.save_pretrained, load=load,
             seed=cfg.seed, run_config=cfg)
print(result)
