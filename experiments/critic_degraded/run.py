"""Probe: does the critic misread imagined futures because they are blurred, or because they draw the wrong board?

On the UNet's futures the critic ranks the K paths 8-10 points worse than on true ones, even behind a
perfect refusal gate (`experiments/perfect_gate`). Two causes predict different things. If the critic
is thrown by how an imagined frame looks (blur, speckle), a true future degraded to the same PSNR is
misread as much as an imagined one, and a critic trained with such degraded futures would read them.
If the UNet draws the wrong board, a degraded true future is read nearly as well as a sharp one.
This probe values the learner's rollouts rows (their true Δd, grouped by state for the pairwise ranking)
with the trained critic on four futures: the true one, the imagined one (the file
`experiments/critic_imagined/run.py --rows all` wrote), and the true one blurred or noised until its
median PSNR against the true one matches the imagined one's.

    python experiments/critic_degraded/run.py --results ROOT --imagined ROOT/.../imagined_34115.npz [--out FILE.json]
"""

import argparse
from collections import Counter, defaultdict

import numpy as np
import torch

from vgmr.config import load_config
from vgmr.data import ImageDataset
from vgmr.evaluation.accuracy import ranked_pairs
from vgmr.evaluation.validation import psnr
from vgmr.provenance import run_info, write_json_atomic
from vgmr.training.augment import gaussian_blur
from vgmr.training.components import CRITIC_COLUMNS
from vgmr.training.pipeline import Pipeline

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--results", required=True, help="results root whose rollouts stage wrote the critic rows")
parser.add_argument("--imagined", required=True, help="the imagined futures of every row, in the probe's row order")
parser.add_argument("--tasks", type=int, default=100, help="the rows of rollout tasks 0 to N - 1")
parser.add_argument("--out", help="write the metrics here as JSON, with the config and revision")
args = parser.parse_args()

cfg = load_config("default")
pipeline = Pipeline(cfg, args.results)
source = ImageDataset(pipeline.data_dir("rollouts") / "critic", "critic",
                      columns=[*CRITIC_COLUMNS, "task_seed", "config", "step"])
seeds = ImageDataset(pipeline.data_dir("rollouts") / "critic", "critic", columns=["task_seed"])  # no images: fast
order = np.random.default_rng(cfg.seed).permutation(len(source))  # the row order critic_imagined imagined in
imagined = np.load(args.imagined)["images"]  # (N, H, W, 3)
if len(imagined) != len(source):
    parser.error(f"--imagined holds {len(imagined)} futures; the rollouts hold {len(source)} rows: pass the file "
                 "that `critic_imagined/run.py` wrote for all rows")
# every row of the first tasks, so that each state keeps its K paths; all rows would not fit in memory
kept = [at for at, index in enumerate(order) if seeds[int(index)]["task_seed"] < args.tasks]
rows = [source[int(order[at])] for at in kept]
imagined = imagined[kept]
true = np.stack([row["future_image"] for row in rows])  # (N, H, W, 3)
target_psnr = float(np.median(psnr(imagined, true)))  # the median: an unchanged frame is +inf dB


def noised(images: np.ndarray, scale: float) -> np.ndarray:
    """uint8 (N, H, W, 3) images plus Gaussian noise of standard deviation `scale`, drawn 512 images at a time."""
    noise = np.random.default_rng(cfg.seed)
    return np.concatenate([np.clip(images[at:at + 512] + noise.normal(0, scale, images[at:at + 512].shape)
                                   .astype(np.float32), 0, 255).round().astype(np.uint8)
                           for at in range(0, len(images), 512)])


def matched(degrade, low: float, high: float) -> tuple[float, np.ndarray]:
    """The strength (bisected on 512 rows) at which `degrade` gives the imagined futures' median PSNR."""
    sample = true[:512]
    for _ in range(20):
        middle = (low + high) / 2
        low, high = (middle, high) if np.median(psnr(degrade(sample, middle), sample)) > target_psnr else (low, middle)
    return middle, degrade(true, middle)


sigma, blurred_true = matched(gaussian_blur, 0.1, 8.0)
scale, noised_true = matched(noised, 0.1, 80.0)
futures = {"true": true, "imagined": imagined, f"true blurred (sigma {sigma:.2f})": blurred_true,
           f"true noised (std {scale:.1f})": noised_true}
critic = pipeline.load_critic()
truth = np.array([row["delta_d"] for row in rows], dtype=float)
groups = defaultdict(list)  # the K paths of one state
for index, row in enumerate(rows):
    groups[(row["task_seed"], row["config"], row["step"])].append(index)
metrics = {"rows": len(rows), "states": len(groups), "imagined_psnr": target_psnr}
for name, images in futures.items():
    estimates = []
    with torch.no_grad():
        for at in range(0, len(rows), 256):
            part = rows[at:at + 256]
            estimates.append(critic([r["image"] for r in part], images[at:at + 256], [r["goal_image"] for r in part],
                                    [r["plan"] for r in part]).clamp(-cfg.data.horizon, cfg.data.horizon).numpy())
    estimate = np.concatenate(estimates)
    counts = sum((ranked_pairs(list(estimate[ids]), list(truth[ids])) for ids in groups.values()), Counter())
    metrics[name] = {"psnr": float(np.median(psnr(images, true))), "mse": float(np.mean((estimate - truth) ** 2)),
                     "ranking": counts["right"] / max(counts["pairs"], 1), "pairs": counts["pairs"]}
    print(f"{name:28s} median PSNR {metrics[name]['psnr']:5.1f} dB  MSE {metrics[name]['mse']:.3f}  "
          f"ranking {metrics[name]['ranking']:.1%} of {counts['pairs']} pairs", flush=True)
if args.out:
    write_json_atomic(args.out, run_info(cfg, metrics=metrics, results=args.results, imagined=args.imagined))
