"""Probe: the diffusion search's paths, valued by the critic on their true futures.

`ours_always_reflect` on diffusion futures solves fewer tasks than on simulated ones. Two things differ:
the plans (continued at imagined images) and what the critic reads (the imagined last image). Here the
search imagines with the UNet as in `vgmr eval`, and the policy continues and reflects on those paths,
but the critic reads the simulator's rendering of the state each path's actions lead to. A run that
solves what the simulated futures solve puts the gap in the critic's input image; one that solves what
the diffusion futures solve puts it in the plans. `--continuation-root ROOT` lets ROOT's post-trained
policy continue the paths, as `experiments/continuation_policy` does.

    python experiments/critic_true_future/run.py --task-seeds FILE --out CSV [--continuation-root ROOT]
        [--processes 2] [--set section__field=value]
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

METHOD, DYNAMICS = "ours_always_reflect", "diffusion"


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


def make_agent(overrides: list[str], continuation_root: str | None) -> CriticOnTrueFutures:
    shipped = store(overrides)
    agent = build_agent(METHOD, DYNAMICS, shipped, seed=shipped.config.seed)
    if continuation_root:
        agent.continuation_policy = store(overrides, continuation_root).load_policy("posttrain")
    return CriticOnTrueFutures(agent)


def make_record(overrides: list[str], continuation_root: str | None) -> dict:
    shipped = store(overrides)
    record = {**agent_record(METHOD, DYNAMICS, shipped, seed=shipped.config.seed), "critic_reads": "true futures"}
    if continuation_root:
        continuing = store(overrides, continuation_root)
        record["continuation_policy"] = {"fingerprint": continuing.fingerprint("posttrain"),
                                         "weights": continuing.weights_digest("posttrain")}
    return record


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task-seeds", required=True, help="file of task seeds, one a line")
    parser.add_argument("--out", required=True, help="episode CSV (finished episodes are kept and skipped)")
    parser.add_argument("--processes", type=int, default=2, help="processes of one thread each")
    parser.add_argument("--continuation-root", help="results root whose default/checkpoints/posttrain continues "
                        "the paths (default: the shipped policy)")
    parser.add_argument("--set", action="append", default=[], metavar="section__field=value")
    args = parser.parse_args()
    agent = (args.set, args.continuation_root)
    evaluate(partial(make_agent, *agent), METHOD, DYNAMICS, load_seeds(args.task_seeds), 1, args.out,
             store(args.set).config.env, processes=args.processes, make_record=partial(make_record, *agent))
    print(f"episodes in {args.out}")
