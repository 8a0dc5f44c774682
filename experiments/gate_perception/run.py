"""Probe: does the perception head read the goal's order better after more training, and the gate with it?

The refusal gate asks the vision stage's perception head whether an insertion is refused for the
order; at 0.8 it lets 17 of 76 held-out order refusals through (`experiments/perceived_order`), and
behind it 14.6 % of the refused first actions are still drawn as a change. The head reads 77 % of
the held-out boards' dependency pairs, and the vision stage stopped at its `max_epochs` (3) with
the validation loss still falling (0.87, 0.62, 0.46). Its validation rows are states of its own
1,800 boards, though, and a goal image is one per board. This probe trains the shipped tower and
head further on those boards' expert episodes (collected into ROOT) and, with `--boards N`, on one
state of each of N more boards (seeds from 2000 on, none in seeds/: each gives its goal image and
its initial state), reports the head's accuracy on the held-out boards before and after, and
leaves the model where `experiments/perceived_order` and `experiments/perfect_gate --results ROOT`
read it. Only the gate reads it: the policies keep the tower they were trained with.

    python experiments/gate_perception/run.py --results ROOT [--boards 0] [--epochs 2] [--lr 1e-3] [--out FILE.json]
"""

import argparse
import dataclasses
import multiprocessing
from pathlib import Path

import numpy as np
from torch.utils.data import ConcatDataset

from vgmr.config import TrainConfig, load_config
from vgmr.env import AssemblyEnv, Expert, generate_task
from vgmr.evaluation.accuracy import vision_accuracy
from vgmr.models import VLMPolicy
from vgmr.models.store import CheckpointStore
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds
from vgmr.training.loop import fit
from vgmr.training.pipeline import Pipeline
from vgmr.training.vision import PerceptionExamples, PerceptionObjective, collate, perception_labels


def board_row(seed: int) -> dict:
    """The goal image, initial image and perception labels of task `seed`, configuration 0."""
    task = generate_task(seed, level=CONFIG.env.level, config=0)
    env = AssemblyEnv(task, image_size=CONFIG.env.image_size)
    obs, _ = env.reset(seed=0)
    row = {"goal_image": obs["goal_image"], "image": obs["image"], **perception_labels(Expert(task), env.get_state())}
    env.close()
    return row


CHUNK = 5000
"""boards per cached file: a larger --boards reuses the files a smaller one wrote"""


def extra_boards(count: int, cache: Path, processes: int = 2) -> list[dict]:
    """One row of each of the first `count` boards beyond seeds/ (cached in `cache`, CHUNK boards a file)."""
    reserved = {seed for split in ("train", "tuning", "heldout", "eval") for seed in load_seeds(split)}
    seeds = [seed for seed in range(2000, 2000 + 2 * count) if seed not in reserved][:count]
    rows = []
    for start in range(0, count, CHUNK):
        file = cache / f"boards_{start}_{start + CHUNK}.npz"
        if not file.exists():
            with multiprocessing.get_context("spawn").Pool(processes) as pool:
                made = pool.map(board_row, seeds[start:start + CHUNK], chunksize=64)
            np.savez(file, **{key: np.stack([row[key] for row in made]) for key in made[0]})
        stored = np.load(file)
        rows += [{key: stored[key][i] for key in stored.files} for i in range(len(stored["image"]))]
    return rows[:count]


CONFIG = load_config("default")


def main() -> None:  # the spawned board makers import this file: run only as a script
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", required=True, help="scratch results root: the boards and the model go there")
    parser.add_argument("--boards", type=int, default=0, help="boards beyond seeds/, one state each")
    parser.add_argument("--epochs", type=int, default=2, help="further epochs over the boards")
    parser.add_argument("--lr", type=float, default=1e-3, help="learning rate, decayed by a cosine to 0")
    parser.add_argument("--tasks", type=int, default=30, help="held-out boards the accuracy is read on")
    parser.add_argument("--only-boards", action="store_true", help="make and cache the boards, train nothing")
    parser.add_argument("--processes", type=int, default=2, help="processes that make the boards")
    parser.add_argument("--out")
    args = parser.parse_args()

    if args.only_boards:
        extra_boards(args.boards, Path(args.results), args.processes)
        return
    cfg = CONFIG
    pipeline = Pipeline(cfg, args.results)
    heldout = (load_seeds("heldout")[:args.tasks], 1, cfg.env.level, cfg.env.image_size)
    objective = PerceptionObjective(VLMPolicy(cfg.vlm))
    objective.load_pretrained(CheckpointStore(cfg, "results").stage_dir("vision") / "best")  # the shipped one
    before = vision_accuracy(objective, *heldout)
    print(f"shipped head on {args.tasks} held-out boards: {before}", flush=True)
    pipeline.collect_perception()
    examples = PerceptionExamples(pipeline.data_dir("perception") / "demos")
    if args.boards:
        boards = extra_boards(args.boards, Path(args.results), args.processes)
        print(f"{len(boards)} more boards, one state each", flush=True)
        examples = ConcatDataset([examples, boards])
    config = TrainConfig(lr=args.lr, schedule="cosine", max_epochs=args.epochs, batch_size=cfg.train_vision.batch_size)
    result = fit(objective, examples, config, pipeline.checkpoint("vision"), collate,
                 fingerprint=f"gate-perception-{args.boards}-{args.epochs}-{args.lr}",
                 save=objective.save_pretrained, load=objective.load_pretrained, seed=cfg.seed, run_config=cfg)
    print(result, flush=True)
    after = vision_accuracy(objective, *heldout)
    print(f"trained further: {after}")
    if args.out:
        write_json_atomic(args.out, run_info(cfg, shipped=before, trained_further=after, boards=args.boards,
                                             epochs=args.epochs, lr=args.lr, fit=dataclasses.asdict(result),
                                             results=args.results, heldout_tasks=args.tasks))


if __name__ == "__main__":
    main()
