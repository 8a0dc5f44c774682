"""Probe: a results root's policy, its proposals on the held-out expert states, as `vgmr validate` scores them.

A recipe variant trained with the command line into a results root of its own (`vgmr train STAGE --results
ROOT --set ...`) is scored here without the rest of `vgmr validate`, which would need every stage: the share of
held-out expert states at which the policy's top proposal is the expert's action and an optimal one, by decision
kind (the held piece, the next piece to pick, unblocking). For example, 16 image tokens an image (patch 24)
against the run of the same data at 36 (patch 16):

    python experiments/proposal_accuracy/run.py --results ROOT --set vlm__patch_size=24 --name patch24 --out FILE
    python experiments/proposal_accuracy/run.py --results RUN --name patch16 --out FILE

Each call adds its NAME to FILE (a JSON object of name -> shares and counts).
"""

import argparse
import json
from pathlib import Path

from vgmr.config import load_config, parse_override
from vgmr.errors import read_json
from vgmr.evaluation.accuracy import proposal_accuracy
from vgmr.models.store import CheckpointStore
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--results", required=True, help="results root whose <root>/default/checkpoints/STAGE scores")
    parser.add_argument("--stage", default="pretrain", choices=("pretrain", "posttrain"))
    parser.add_argument("--name", required=True, help="the key of this policy in --out")
    parser.add_argument("--out", required=True, help="JSON file the result is added to")
    parser.add_argument("--set", action="append", default=[], metavar="section__field=value")
    args = parser.parse_args()
    config = load_config("default", **dict(parse_override(item) for item in args.set))
    store = CheckpointStore(config, args.results)
    shares = proposal_accuracy(store.load_policy(args.stage), load_seeds("heldout"), 1, config.env.level,
                               config.env.image_size)
    out = Path(args.out)
    results = read_json(out, "move it aside: it holds the policies scored before") if out.is_file() else {}
    results[args.name] = run_info(config, overrides=args.set, stage=args.stage, results=args.results,
                                  weights=store.weights_digest(args.stage), accuracy=shares)
    write_json_atomic(out, results)
    print(args.name, json.dumps(shares))
