"""Probe: does the UNet draw the right board H steps ahead? The perception head reads imagined futures.

A critic trained to read blurred true futures reads them as well as sharp ones, and still misreads the
UNet's (`experiments/critic_degraded`): what the UNet draws is wrong, not only blurred. This probe asks
the vision stage's perception head where each piece is (`PLACEMENT_CLASSES`) in the true future of a
rollout row's plan, in the same future blurred to the imagined futures' PSNR, and in the imagined
future (the file `experiments/critic_imagined/run.py` wrote for all rows), against the true future
state: over every piece of the task, and over the pieces the plan moves, where a copy of the
current frame is wrong. Without `--imagined` it imagines the futures with ROOT's dynamics (trained, else
shipped), behind the gate when `--set dynamics__gate_refusals=true` says so.

    python experiments/imagined_boards/run.py --results ROOT [--imagined FILE.npz] [--tasks 30] [--sigma 1.83]
        [--set dynamics__gate_refusals=true --set validity__insert_threshold=0.8] [--out FILE.json]
"""

import argparse
import json

import numpy as np
import torch

from vgmr.config import load_config, parse_override
from vgmr.data import ImageDataset
from vgmr.env import COLORS, Expert, State, Task
from vgmr.evaluation.validation import imagine_plans
from vgmr.provenance import run_info, write_json_atomic
from vgmr.training.augment import gaussian_blur
from vgmr.training.pipeline import Pipeline
from vgmr.training.vision import perception_labels

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--results", required=True, help="results root whose rollouts stage wrote the critic rows")
parser.add_argument("--imagined", help="the imagined futures of every row, in critic_imagined's order "
                                        "(default: imagine them with ROOT's dynamics)")
parser.add_argument("--tasks", type=int, default=30, help="the rows of rollout tasks 0 to N - 1")
parser.add_argument("--sigma", type=float, default=1.83, help="blur of the true futures, in pixels "
                    "(1.83: the imagined futures' median PSNR, critic_degraded)")
parser.add_argument("--set", action="append", default=[], metavar="SECTION__FIELD=VALUE",
                    help="configuration override, repeatable (e.g. dynamics__gate_refusals=true)")
parser.add_argument("--out", help="write the metrics here as JSON, with the config and revision")
args = parser.parse_args()

cfg = load_config("default", **dict(parse_override(item) for item in args.set))
pipeline = Pipeline(cfg, args.results)
columns = ["task", "state", "future_state", "image", "goal_image", "future_image", "plan"]
source = ImageDataset(pipeline.data_dir("rollouts") / "critic", "critic", columns=columns)
seeds = ImageDataset(pipeline.data_dir("rollouts") / "critic", "critic", columns=["task_seed"])  # no images: fast
order = np.random.default_rng(cfg.seed).permutation(len(source))  # the row order critic_imagined imagined in
kept = [at for at, index in enumerate(order) if seeds[int(index)]["task_seed"] < args.tasks]
rows = [source[int(order[at])] for at in kept]
goals = np.stack([row["goal_image"] for row in rows])
if args.imagined:
    imagined = np.load(args.imagined)["images"]  # (all rows, H, W, 3)
    if len(imagined) != len(source):
        parser.error(f"--imagined holds {len(imagined)} futures; the rollouts hold {len(source)} rows: pass the "
                     "file that `critic_imagined/run.py` wrote for all rows")
    imagined = imagined[kept]
else:
    with torch.no_grad():
        imagined = imagine_plans(pipeline.load_dynamics(), np.stack([row["image"] for row in rows]),
                                 [row["plan"] for row in rows], batch_size=64, goal_images=goals)


def placements(row: dict, key: str) -> np.ndarray:
    """(C,) placement class of each palette colour in the row's `key` state; -1 for colours not in the task."""
    task = Task.from_json(row["task"])
    labels = perception_labels(Expert(task), State.from_dict(json.loads(row[key])))["placement"]
    return np.where([color in task.colors for color in COLORS], labels, -1)


truth = np.stack([placements(row, "future_state") for row in rows])  # (N, C)
moved = (truth != np.stack([placements(row, "state") for row in rows])) & (truth >= 0)  # (N, C)
true = np.stack([row["future_image"] for row in rows])
futures = {"true": true, f"true blurred (sigma {args.sigma})": gaussian_blur(true, args.sigma), "imagined": imagined}
perception = pipeline.store.load_perception("vision")
metrics = {"rows": len(rows), "pieces": int((truth >= 0).sum()), "moved_pieces": int(moved.sum())}
for name, images in futures.items():
    read = []
    with torch.no_grad():
        for at in range(0, len(rows), 64):
            _, placement, _ = perception.predict({"goal_image": goals[at:at + 64], "image": images[at:at + 64]})
            read.append(placement.argmax(-1).numpy())
    right = np.concatenate(read) == truth  # (N, C)
    metrics[name] = {"pieces": float(right[truth >= 0].mean()), "moved_pieces": float(right[moved].mean()),
                     "whole_board": float(np.all(right | (truth < 0), axis=1).mean())}
    print(f"{name:26s} placement read right: {metrics[name]['pieces']:.1%} of pieces, "
          f"{metrics[name]['moved_pieces']:.1%} of the {moved.sum()} the plans move, "
          f"whole board {metrics[name]['whole_board']:.1%} of {len(rows)}", flush=True)
if args.out:
    write_json_atomic(args.out, run_info(cfg, metrics=metrics, results=args.results, imagined=args.imagined,
                                         tasks=args.tasks, sigma=args.sigma, overrides=args.set))
