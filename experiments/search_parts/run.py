"""Probe: the diffusion search with one of its parts replaced, in closed loop.

`ours_always_reflect` on diffusion futures solves fewer tasks than on simulated ones. Two things differ:
the plans, which the policy continues at imagined images, and what the critic reads, the imagined last
image. The shipped policy proposes, feeds the trigger and reflects as in `vgmr eval`; then

- `--continuation-root ROOT`: ROOT's post-trained policy continues the search's paths at their imagined
  images (`ValueGuidedAgent.continuation_policy`), for example the one `experiments/policy_imagined`
  fine-tuned on imagined images, so that a difference is the continuations' alone;
- `--critic-on-true-futures`: the critic reads the simulator's rendering of the state each path's
  actions lead to instead of the imagined last image.

    python experiments/search_parts/run.py --task-seeds FILE --out CSV [--continuation-root ROOT]
        [--critic-on-true-futures] [--method ours_always_reflect] [--dynamics diffusion] [--processes 2]
        [--set section__field=value]

The episode file's run record names what was replaced; `vgmr compare CSV OTHER.csv` pairs it with the
run of the shipped planner.
"""

import argparse
import dataclasses
from functools import partial

from vgmr.agents.catalogue import agent_record, build_agent
from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.config import load_config, parse_override
from vgmr.evaluation.harness import evaluate
from vgmr.models.dynamics import SimDynamics
from vgmr.models.store import CheckpointStore
from vgmr.seeds import load_seeds


class CriticOnTrueFutures(ValueGuidedAgent):
    """A value-guided agent whose critic reads the true image of each imagined path's last state."""

    def __init__(self, agent: ValueGuidedAgent):
        super().__init__(agent.policy, agent.dynamics, agent.config, critic=agent.critic, trigger=agent.trigger)
        self.continuation_policy = agent.continuation_policy
        self.needs_state = True  # the search follows each path's true states beside its images
        self.renderer = SimDynamics(image_size=agent.critic.config.image_size)

    def advantages(self, obs, paths):
        self.renderer.bind(obs["task"])
        futures = self.renderer.render([path.states[-1] for path in paths])  # (K, H, W, 3)
        seen = [dataclasses.replace(path, images=[*path.images[:-1], future]) for path, future in zip(paths, futures)]
        return super().advantages(obs, seen)


def store(overrides: list[str], root: str = "results") -> CheckpointStore:
    return CheckpointStore(load_config("default", **dict(parse_override(item) for item in overrides)), root)


def make_agent(method: str, dynamics: str, overrides: list[str], continuation_root: str | None,
               critic_on_true_futures: bool) -> ValueGuidedAgent:
    shipped = store(overrides)
    agent = build_agent(method, dynamics, shipped, seed=shipped.config.seed)
    if continuation_root:
        agent.continuation_policy = store(overrides, continuation_root).load_policy("posttrain")
    return CriticOnTrueFutures(agent) if critic_on_true_futures else agent


def make_record(method: str, dynamics: str, overrides: list[str], continuation_root: str | None,
                critic_on_true_futures: bool) -> dict:
    shipped = store(overrides)
    record = agent_record(method, dynamics, shipped, seed=shipped.config.seed)
    if continuation_root:
        continuing = store(overrides, continuation_root)
        record["continuation_policy"] = {"fingerprint": continuing.fingerprint("posttrain"),
                                         "weights": continuing.weights_digest("posttrain")}
    if critic_on_true_futures:
        record["critic_reads"] = "true futures"
    return record


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task-seeds", required=True, help="file of task seeds, one a line")
    parser.add_argument("--out", required=True, help="episode CSV (finished episodes are kept and skipped)")
    parser.add_argument("--continuation-root", help="results root whose default/checkpoints/posttrain continues "
                        "the paths (default: the shipped policy)")
    parser.add_argument("--critic-on-true-futures", action="store_true",
                        help="the critic reads the true image of each path's last state")
    parser.add_argument("--method", default="ours_always_reflect",
                        choices=("ours", "ours_always_reflect", "ours_oracle", "ours_oracle_always_reflect"))
    parser.add_argument("--dynamics", default="diffusion", choices=("sim", "diffusion"))
    parser.add_argument("--processes", type=int, default=2, help="processes of one thread each")
    parser.add_argument("--set", action="append", default=[], metavar="section__field=value")
    args = parser.parse_args()
    if args.critic_on_true_futures and args.method.startswith("ours_oracle"):
        parser.error(f"--critic-on-true-futures with --method {args.method}; allowed: a method valued by the critic")
    agent = (args.method, args.dynamics, args.set, args.continuation_root, args.critic_on_true_futures)
    evaluate(partial(make_agent, *agent), args.method, args.dynamics, load_seeds(args.task_seeds), 1, args.out,
             store(args.set).config.env, processes=args.processes, make_record=partial(make_record, *agent))
    print(f"episodes in {args.out}")
