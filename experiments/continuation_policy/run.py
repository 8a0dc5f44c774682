"""Probe: the shipped policy proposes and reflects, and another one continues the search's paths.

The search's later depths ask the policy for the next actions at each path's imagined image
(`vgmr.planner.search.imagine_paths`). Here the post-trained policy of ROOT does that, for example the
one `experiments/policy_imagined` fine-tuned on imagined images, while the shipped post-trained policy
proposes, reflects and feeds the trigger as in `vgmr eval`. So a closed-loop difference is that of the
continuations alone, not of a policy that also proposes differently.

    python experiments/continuation_policy/run.py --continuation-root ROOT --method ours_always_reflect
        --dynamics diffusion --task-seeds FILE --out CSV [--processes 2] [--set section__field=value]

The episode file's run record names both policies' fingerprints; `vgmr compare CSV OTHER.csv` pairs it
with the run of the shipped policy alone.
"""

import argparse
from functools import partial

from vgmr.agents.catalogue import agent_record, build_agent
from vgmr.config import load_config, parse_override
from vgmr.evaluation.harness import evaluate
from vgmr.models.store import CheckpointStore
from vgmr.seeds import load_seeds


def stores(overrides: list[str], continuation_root: str) -> tuple[CheckpointStore, CheckpointStore]:
    """The shipped models' store, and the one whose post-trained policy continues the paths."""
    config = load_config("default", **dict(parse_override(item) for item in overrides))
    return CheckpointStore(config, "results"), CheckpointStore(config, continuation_root)


def make_agent(method: str, dynamics: str, overrides: list[str], continuation_root: str):
    shipped, continuing = stores(overrides, continuation_root)
    agent = build_agent(method, dynamics, shipped, seed=shipped.config.seed)
    agent.continuation_policy = continuing.load_policy("posttrain")
    return agent


def make_record(method: str, dynamics: str, overrides: list[str], continuation_root: str) -> dict:
    shipped, continuing = stores(overrides, continuation_root)
    return {**agent_record(method, dynamics, shipped, seed=shipped.config.seed),
            "continuation_policy": {"fingerprint": continuing.fingerprint("posttrain"),
                                    "weights": continuing.weights_digest("posttrain")}}


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--continuation-root", required=True,
                        help="results root whose default/checkpoints/posttrain continues the paths")
    parser.add_argument("--method", default="ours_always_reflect",
                        choices=("ours", "ours_always_reflect", "ours_oracle", "ours_oracle_always_reflect"))
    parser.add_argument("--dynamics", default="diffusion", choices=("sim", "diffusion"))
    parser.add_argument("--task-seeds", required=True, help="file of task seeds, one a line")
    parser.add_argument("--out", required=True, help="episode CSV (finished episodes are kept and skipped)")
    parser.add_argument("--processes", type=int, default=2, help="processes of one thread each")
    parser.add_argument("--set", action="append", default=[], metavar="section__field=value")
    args = parser.parse_args()
    agent = (args.method, args.dynamics, args.set, args.continuation_root)
    config = stores(args.set, args.continuation_root)[0].config
    evaluate(partial(make_agent, *agent), args.method, args.dynamics, load_seeds(args.task_seeds), 1, args.out,
             config.env, processes=args.processes, make_record=partial(make_record, *agent))
    print(f"episodes in {args.out}")
