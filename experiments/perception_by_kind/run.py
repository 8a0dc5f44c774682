"""What the `default` pre-trained policy perceives and gets wrong, per decision kind.

    python experiments/perception_by_kind/run.py [--policy pretrain | --checkpoint DIR]

On the expert states of the held-out tasks (`seeds/heldout.txt`, configuration 0), as
`vgmr validate` walks them: how often the policy's description names the blocking pieces
and the off-board pieces right (exactly, and as a set), how many goal-order pairs its
"bottom to top" puts in the right order (0.5 is chance), and what its non-optimal proposals
are. Prints JSON.
"""

import argparse
import json
from collections import Counter
from itertools import islice

from vgmr.config import load_config
from vgmr.env import Expert
from vgmr.evaluation.accuracy import expert_steps
from vgmr.evaluation.harness import one_step_advantage
from vgmr.models import Context, VLMPolicy, describe_scene
from vgmr.models.prompts import scene_fields
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import Pipeline


def ordered_pairs(truth: list[str], said: list[str]) -> tuple[int, int]:
    """(pairs of `truth` that `said` puts in the same order, all pairs of `truth`)."""
    position = {color: i for i, color in enumerate(said)}
    pairs = [(a, b) for i, a in enumerate(truth) for b in truth[i + 1:]]
    return sum(a in position and b in position and position[a] < position[b] for a, b in pairs), len(pairs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--policy", default="pretrain", choices=("pretrain", "posttrain", "reflectvlm"))
    parser.add_argument("--checkpoint", help="a policy directory (a probe's) instead of a pipeline stage's")
    args = parser.parse_args()
    policy = (VLMPolicy.from_pretrained(args.checkpoint) if args.checkpoint
              else Pipeline(load_config("default")).load_policy(args.policy))
    total, exact, as_set, mistakes, pairs_right, pairs = Counter(), Counter(), Counter(), Counter(), 0, 0
    steps = expert_steps(load_seeds("seeds/heldout.txt"), 1)
    while batch := list(islice(steps, 16)):
        described = policy.describe([Context(s.obs["goal_image"], s.obs["image"], colors=s.obs["colors"], describe=True)
                                     for s in batch])
        proposed = policy.propose([Context(s.obs["goal_image"], s.obs["image"], s.history, s.obs["colors"])
                                   for s in batch], width=1)
        for step, answer, proposal in zip(batch, described, proposed):
            task, state = step.obs["task"], step.obs["state"]
            expert = Expert(task)
            truth, said = scene_fields(describe_scene(expert, state)), scene_fields(answer)
            total[step.kind] += 1
            for name in ("blocking", "off board"):
                exact[f"{step.kind}: {name}"] += said.get(name) == truth[name]
                as_set[f"{step.kind}: {name}"] += set(said.get(name, "").split(" , ")) == set(truth[name].split(" , "))
            right, n = ordered_pairs(truth["bottom to top"].split(" , "), said.get("bottom to top", "").split(" , "))
            pairs_right, pairs = pairs_right + right, pairs + n
            action = proposal.actions[0]
            if one_step_advantage(task, expert, state, action) != 1:
                verb = " ".join(action.split()[:-1]) or action
                if verb == "pick up":
                    verb += " an inserted piece" if action.split()[-1] in state.inserted() else " an off-board piece"
                mistakes[f"{step.kind}: {verb}"] += 1
    share = lambda counts: {key: round(value / total[key.split(':')[0]], 3) for key, value in sorted(counts.items())}
    print(json.dumps({"policy": args.checkpoint or args.policy, "states": dict(total), "describe_exact": share(exact),
                      "describe_as_set": share(as_set), "goal_order_pairs_in_order": round(pairs_right / pairs, 3),
                      "non_optimal_proposals": dict(sorted(mistakes.items()))}, indent=2))


if __name__ == "__main__":
    main()
