"""Per-step proposal accuracy against the expert, along the expert's own trajectories.

Split by the kind of decision, because they differ in difficulty: with a piece in
hand ("held": insert, reorient or put down), choosing the next piece to pick up
("pick"), and choosing which blocking piece to take out first ("unblock"). The same walk
measures reflection: what the agent's search finds and what its decoding makes of it, and
perception: which fields of `describe_scene` the policy reads off the images.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from itertools import islice
from typing import Any

import numpy as np

from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.env import AssemblyEnv, Expert, State, Task, generate_task
from vgmr.env.rules import next_state
from vgmr.evaluation.harness import one_step_advantage
from vgmr.models import Context, VLMPolicy, describe_scene
from vgmr.models.prompts import SCENE_FIELDS, scene_fields

KINDS = ("held", "pick", "unblock")


def decision_kind(expert: Expert, state: State) -> str:
    if state.held is not None:
        return "held"
    return "unblock" if expert.blockers(state) else "pick"


@dataclass
class ExpertStep:
    """One state on the expert's trajectory, as an agent would meet it."""

    obs: dict
    """the env's observation (goal image, image) with the task's colours and the true state"""
    history: list[str]
    action: str
    """the expert's action"""
    kind: str
    """decision_kind of the state"""


def expert_steps(seeds: Iterable[int], n_configs: int, level: str = "hard",
                 image_size: int = 96) -> Iterator[ExpertStep]:
    """Every state of the expert's trajectory on each seed x configuration (ε = 0)."""
    for seed in seeds:
        for config in range(n_configs):
            task = generate_task(seed, level=level, config=config)
            env = AssemblyEnv(task, image_size=image_size)
            obs, _ = env.reset(seed=0)
            expert, history = Expert(task), []
            while not env.is_success():
                state = env.get_state()
                action = expert.act(state)
                yield ExpertStep({**obs, "colors": list(task.colors), "task": task, "state": state},
                                 list(history), action, decision_kind(expert, state))
                obs, *_ = env.step(action)
                history.append(action)
            env.close()


def _shares(right: Counter, total: Counter) -> dict[str, float]:
    result = {kind: right[kind] / total[kind] for kind in KINDS if total[kind]}
    result["all"] = sum(right.values()) / max(sum(total.values()), 1)
    return result


def proposal_accuracy(policy: VLMPolicy, seeds: Iterable[int], n_configs: int, level: str = "hard",
                      image_size: int = 96, batch_size: int = 16) -> dict[str, float]:
    """Share of expert states where the policy's top proposal is the expert's action, per
    decision kind and over all ("all"); the share where it is optimal ("optimal_<kind>": one
    step closer to the goal, as the expert's action is, e.g. another piece that can go in
    now), and the number of states ("n_<kind>")."""
    right, optimal, total = Counter(), Counter(), Counter()
    steps = expert_steps(seeds, n_configs, level, image_size)
    while batch := list(islice(steps, batch_size)):
        contexts = [Context(s.obs["goal_image"], s.obs["image"], s.history, s.obs["colors"]) for s in batch]
        for proposal, step in zip(policy.propose(contexts, width=1), batch):
            task, action = step.obs["task"], proposal.actions[0]
            right[step.kind] += action == step.action
            optimal[step.kind] += one_step_advantage(task, Expert(task), step.obs["state"], action) == 1
            total[step.kind] += 1
    optimal_shares = {f"optimal_{kind}": share for kind, share in _shares(optimal, total).items()}
    return {**_shares(right, total), **optimal_shares, **{f"n_{kind}": total[kind] for kind in KINDS}}


def reflection_counts(task: Task, state: State, proposed: str, final: str) -> Counter:
    """What one reflection at `state` made of its proposal: counts of `n` (1), `proposal_optimal` and
    `reflected_optimal` (one step closer to the goal, as the expert's action is), `broke` (an optimal
    proposal replaced by a non-optimal action) and `fixed` (the reverse)."""
    expert = Expert(task)
    was, now = (one_step_advantage(task, expert, state, action) == 1 for action in (proposed, final))
    return Counter(n=1, proposal_optimal=was, reflected_optimal=now, broke=was and not now, fixed=now and not was)


def _reflect(agent: ValueGuidedAgent, step: ExpertStep) -> tuple[dict[str, Any], Counter]:
    """The agent's step info at `step`, and `reflection_counts` of it."""
    _, info = agent.act(step.obs, step.history)
    return info, reflection_counts(step.obs["task"], step.obs["state"], info["proposed"], info["final"])


def reflection_accuracy(agent: ValueGuidedAgent, steps: Iterable[ExpertStep]) -> dict[str, float]:
    """What reflection makes of its search at `steps` (e.g. `expert_steps`), reflecting on every step.

    Per decision kind (and "all"), the share of states where the expert's action is
    `proposal_*` the agent's proposal, `reflected_*` its final action, `best_path_*` the
    first action of the path with the highest Δd, and `in_paths_*` the first action of
    any path. With the oracle value, best_path is what reflection could reach by reading
    the feedback right. Over all states: the shares of `reflection_counts`, and
    `ranking_accuracy`: over the pairs of paths whose true Δd differ, the share that the
    agent's value orders as the truth does (the critic reads the futures the agent's
    dynamics imagined). Build `agent` with use_trigger=False.
    """
    if agent.config.use_trigger:
        raise ValueError("reflection_accuracy needs an agent with use_trigger=False (it measures every step)")
    counts = {name: Counter() for name in ("proposal", "reflected", "best_path", "in_paths")}
    total, changes, pairs = Counter(), Counter(), Counter()
    for step in steps:
        info, change = _reflect(agent, step)
        firsts = [plan[0] for plan in info["plans"]]
        best = firsts[int(np.argmax(info["advantages"]))]  # ties: the earlier (more probable) path
        for name, right in (("proposal", info["proposed"] == step.action), ("reflected", info["final"] == step.action),
                            ("best_path", best == step.action), ("in_paths", step.action in firsts)):
            counts[name][step.kind] += right
        total[step.kind] += 1
        changes.update(change)
        task, state = step.obs["task"], step.obs["state"]
        expert = Expert(task)
        pairs.update(ranked_pairs(info["advantages"], [true_advantage(expert, state, plan) for plan in info["plans"]]))
    n = changes["n"]
    result = {f"{name}_{kind}": share
              for name, right in counts.items() for kind, share in _shares(right, total).items()}
    result.update({name: changes[name] / max(n, 1)
                   for name in ("proposal_optimal", "reflected_optimal", "broke", "fixed")})
    result.update(ranking_accuracy=pairs["right"] / pairs["pairs"] if pairs["pairs"] else float("nan"),
                  n_pairs=pairs["pairs"], n=n)
    return {**result, **{f"n_{kind}": total[kind] for kind in KINDS}}


def true_advantage(expert: Expert, state: State, plan: list[str]) -> int:
    """Δd of `plan` from `state` by the rules at ε = 0."""
    end = state
    for action in plan:
        end = next_state(expert.task, end, action)
    return expert.distance(state) - expert.distance(end)


def ranked_pairs(estimates: list[float], truth: list[int]) -> Counter:
    """Over the pairs of paths whose true Δd differ: how many ("pairs"), and how many the
    estimates order the same way ("right"; an estimated tie counts as wrong)."""
    counts = Counter()
    for i in range(len(truth)):
        for j in range(i + 1, len(truth)):
            if truth[i] != truth[j]:
                counts["pairs"] += 1
                counts["right"] += (estimates[i] - estimates[j]) * (truth[i] - truth[j]) > 0
    return counts


def feedback_sensitivity(agent: ValueGuidedAgent, seeds: Iterable[int], n_configs: int, level: str = "hard",
                         image_size: int = 96, max_states: int | None = None) -> dict[str, float]:
    """Does the reflect prompt read its feedback? `feedback_counts` of the agent's K plans at each
    expert state, as shares (`feedback_shares`)."""
    counts = Counter()
    for step in islice(expert_steps(seeds, n_configs, level, image_size), max_states):
        _, info = agent.act(step.obs, step.history)
        base = Context(step.obs["goal_image"], step.obs["image"], step.history, step.obs["colors"])
        counts.update(feedback_counts(agent.policy, base, info["plans"], agent.config.horizon))
    return feedback_shares(counts)


def feedback_counts(policy: VLMPolicy, context: Context, plans: list[list[str]], horizon: int) -> Counter:
    """For each plan at `context`, whether the reflect prompt's answer repeats the plan's first action
    when the feedback says Δd = +H, 0 and -H ("repeat_at_<value>"), and how many plans ("n_plans").
    A prompt that ignores its feedback repeats the plan alike at every value; one that reads it repeats
    at +H and departs at -H."""
    counts = Counter(n_plans=len(plans))
    for value in (horizon, 0, -horizon):
        contexts = [Context(context.goal_image, context.image, context.history, context.colors, plan=plan,
                            delta_d=value) for plan in plans]
        answers = [p.actions[0] for p in policy.propose(contexts, width=1)]
        counts[f"repeat_at_{value:+d}"] += sum(answer == plan[0] for answer, plan in zip(answers, plans))
    return counts


def feedback_shares(counts: Counter) -> dict[str, float]:
    """Merged `feedback_counts` as the share of the plans at each feedback value, and their number."""
    n = counts["n_plans"]
    return {**{key: counts[key] / max(n, 1) for key in counts if key.startswith("repeat_at_")}, "n_plans": n}


def describe_accuracy(policy: VLMPolicy, seeds: Iterable[int], n_configs: int, level: str = "hard",
                      image_size: int = 96, batch_size: int = 16) -> dict[str, float]:
    """Share of expert states where the policy's greedy description gets each field of
    `describe_scene` exactly right ("off board", "in hand", "blocking", "bottom to top"),
    with the number of states ("n"). Only meaningful for a policy trained on describe
    examples (data.describe_rate > 0): the goal's order is what choosing the next piece needs."""
    right, n = Counter(), 0
    steps = expert_steps(seeds, n_configs, level, image_size)
    while batch := list(islice(steps, batch_size)):
        contexts = [Context(s.obs["goal_image"], s.obs["image"], colors=s.obs["colors"], describe=True) for s in batch]
        for answer, step in zip(policy.describe(contexts), batch):
            truth = scene_fields(describe_scene(Expert(step.obs["task"]), step.obs["state"]))
            said = scene_fields(answer)
            right.update(name for name, value in truth.items() if said.get(name) == value)
            n += 1
    return {**{name: right[name] / max(n, 1) for name in SCENE_FIELDS}, "n": n}


def vision_accuracy(objective: Any, seeds: Iterable[int], n_configs: int, level: str = "hard",
                    image_size: int = 96) -> dict[str, float]:
    """The vision stage's tower and head (`PerceptionObjective`) on the expert's states:
    `perception_accuracy` of dependency pairs, placements and blocking pieces."""
    from vgmr.training.vision import perception_accuracy, perception_labels

    rows = [{"goal_image": step.obs["goal_image"], "image": step.obs["image"],
             **perception_labels(Expert(step.obs["task"]), step.obs["state"])}
            for step in expert_steps(seeds, n_configs, level, image_size)]
    return perception_accuracy(objective, rows)
