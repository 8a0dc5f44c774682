"""Probe: does the perception head read the goal's order better after more training, and the gate with it?

The refusal gate asks a perception head whether the goal's order allows an insertion or a pick-up.
The vision stage's head reads 77 % of the held-out boards' dependency pairs; its validation rows are
states of its own 1,800 boards, and a goal image is one per board. The `gate_perception` stage trains
that tower and head further on those boards and on one state of `data.n_gate_boards` more. This
probe runs the stage under a scratch ROOT with `--boards` more boards (0: the vision stage's boards
alone), `--epochs` and `--lr`, and reports the head's accuracy on held-out boards before (the
vision stage's) and after. The model stays in ROOT, where `experiments/gate_verdicts` and
`experiments/perfect_gate --results ROOT` read it.

    python experiments/gate_perception/run.py --results ROOT [--boards 10000] [--epochs 3] [--lr 1e-3]
        [--tasks 30] [--only-boards] [--out FILE.json]
"""

import argparse

from vgmr.config import load_config
from vgmr.evaluation.accuracy import vision_accuracy
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import Pipeline

default = load_config("default")
parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--results", required=True, help="scratch results root: the boards and the model go there")
parser.add_argument("--boards", type=int, default=default.data.n_gate_boards,
                    help="boards beyond seeds/, one state each")
parser.add_argument("--epochs", type=int, default=default.train_gate_perception.max_epochs)
parser.add_argument("--lr", type=float, default=default.train_gate_perception.lr, help="decayed by a cosine to 0")
parser.add_argument("--tasks", type=int, default=30, help="held-out boards the accuracy is read on")
parser.add_argument("--only-boards", action="store_true", help="collect the boards, train nothing")
parser.add_argument("--out")
args = parser.parse_args()

cfg = load_config("default", data__n_gate_boards=args.boards, train_gate_perception__max_epochs=args.epochs,
                  train_gate_perception__lr=args.lr)
pipeline = Pipeline(cfg, args.results)
if args.only_boards:
    pipeline.collect_gate_boards()
    raise SystemExit(0)
heldout = (load_seeds("heldout")[:args.tasks], 1, cfg.env.level, cfg.env.image_size)
before = vision_accuracy(pipeline.store.load_perception("vision"), *heldout)
print(f"vision stage's head on {args.tasks} held-out boards: {before}", flush=True)
pipeline.run("gate_perception")
after = vision_accuracy(pipeline.store.load_perception("gate_perception"), *heldout)
print(f"trained further: {after}")
if args.out:
    write_json_atomic(args.out, run_info(cfg, shipped=before, trained_further=after, boards=args.boards,
                                         epochs=args.epochs, lr=args.lr, results=args.results,
                                         fit=pipeline.store.record("gate_perception")["result"],
                                         heldout_tasks=args.tasks))
