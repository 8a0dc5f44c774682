"""Probe: how far would a perfect refusal gate take the critic on imagined futures?

The learned gates leave 14.6-19.6 % of the refused first actions drawn as a change (`vgmr validate`),
and the critic ranks the K imagined paths 10-14 points worse than the true ones. Is the gate the
whole gap, or does the critic also misread the UNet's drawings of accepted actions? This probe runs
`vgmr validate`'s closed-loop diagnostics with one more kind of futures: the UNet's images behind
the env's own verdict on each imagined action (`SimGatedDynamics`; a refused action changes
nothing, as in the env), beside the simulator's and the learned gate's. The perfect gate's rows
bound what any learned gate can give; the gap left to the simulator's rows is the UNet's drawing.

    python experiments/perfect_gate/run.py [--split heldout] [--per-task 7] [--processes 2]
        [--set dynamics__gate_refusals=true --set validity__insert_threshold=0.8] [--results ROOT] [--out FILE.json]
"""

import argparse

from vgmr.config import load_config, parse_override
from vgmr.evaluation.imagination import FUTURES, PERFECT_GATE, closed_loop_diagnostics, table
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds


def main() -> None:  # the diagnostics' spawned processes import this file: run only as a script
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--split", default="heldout", choices=("heldout", "tuning"))
    parser.add_argument("--tasks", type=int, default=30)
    parser.add_argument("--per-task", type=int, default=7)
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--futures", default=",".join((*FUTURES, PERFECT_GATE)))
    parser.add_argument("--set", action="append", default=[], metavar="SECTION__FIELD=VALUE")
    parser.add_argument("--results", default="results",
                        help="results root: its trained models are read before the shipped ones")
    parser.add_argument("--out")
    args = parser.parse_args()

    cfg = load_config("default", **dict(parse_override(item) for item in args.set))
    seeds = load_seeds(args.split)[:args.tasks]
    futures = tuple(args.futures.split(","))
    metrics, _ = closed_loop_diagnostics(cfg, args.results, seeds, args.per_task, args.processes, futures=futures)
    print("\n".join(table(metrics)))
    if args.out:
        write_json_atomic(args.out, run_info(cfg, metrics=metrics, split=args.split, task_seeds=seeds,
                                             per_task=args.per_task, futures=list(futures), overrides=args.set,
                                             results=args.results))
        print(f"written to {args.out}")


if __name__ == "__main__":
    main()
