"""Per-step proposal accuracy against the expert, along the expert's own trajectories.

Split by the kind of decision, because they differ in difficulty: with a piece in
hand ("held": insert, reorient or put down), choosing the next piece to pick up
("pick"), and choosing which blocking piece to take out first ("unblock").
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

from vgmr.env import AssemblyEnv, Expert, State, generate_task
from vgmr.models import Context, VLMPolicy

KINDS = ("held", "pick", "unblock")


def decision_kind(expert: Expert, state: State) -> str:
    if state.held is not None:
        return "held"
    return "unblock" if expert.blockers(state) else "pick"


def proposal_accuracy(policy: VLMPolicy, seeds: Iterable[int], n_configs: int, level: str = "hard",
                      image_size: int = 96, batch_size: int = 16) -> dict[str, float]:
    """Share of expert states where the policy's top proposal is the expert's action, per
    decision kind and over all ("all"), with the number of states ("n_<kind>")."""
    right, total = Counter(), Counter()
    for seed in seeds:
        for config in range(n_configs):
            task = generate_task(seed, level=level, config=config)
            env = AssemblyEnv(task, image_size=image_size)
            obs, _ = env.reset(seed=0)
            expert, history, contexts, answers, kinds = Expert(task), [], [], [], []
            while not env.is_success():
                state = env.get_state()
                contexts.append(Context(obs["goal_image"], obs["image"], list(history), list(task.colors)))
                answers.append(expert.act(state))
                kinds.append(decision_kind(expert, state))
                obs, *_ = env.step(answers[-1])
                history.append(answers[-1])
            env.close()
            for start in range(0, len(contexts), batch_size):
                proposals = policy.propose(contexts[start:start + batch_size], width=1)
                for proposal, answer, kind in zip(proposals, answers[start:], kinds[start:]):
                    right[kind] += proposal.actions[0] == answer
                    total[kind] += 1
    result = {kind: right[kind] / total[kind] for kind in KINDS if total[kind]}
    result["all"] = sum(right.values()) / max(sum(total.values()), 1)
    result.update({f"n_{kind}": total[kind] for kind in KINDS})
    return result
