"""Reflect and critic rows shaped like what the planner asks at inference (section 3.3).

At a state s_t the planner reflects on K plans whose first actions are the policy's
top-K proposals, each with its Δd. Reflect rows taken from the executed trajectory
look different: their plan starts with the executed action, which is the label in most
rows, so the reflect prompt can learn to repeat the plan's first action whatever the
feedback says. `search_plans` instead builds, at every state of a rollout (the learner's
states of Algorithm 1), one plan per top-K first action:

- the first action is the policy's k-th proposal at s_t;
- the next H - 1 actions are the expert's, except that with probability `noise_rate` per
  step a uniformly random well-formed action stands in (the policy's own continuations
  are imperfect, so a good first action does not always reach Δd = H);
- Δd = d(s_t) - d(s_{t+H}) follows the rules at ε = 0, so zero and negative values occur.

Each plan gives a reflect row, answered with the plan's first action when that action is
optimal (reflection should keep a good proposal) and with a*_t otherwise, and a critic
row whose future image is rendered from s_{t+H}.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vgmr.data.io import encode_image
from vgmr.data.trajectory import Trajectory, state_json, step_rows
from vgmr.env import Expert, State, all_actions
from vgmr.env.rules import next_state


@dataclass
class SearchPlan:
    """One plan from s_t: its actions, the state it reaches and its true Δd."""

    actions: list[str]
    end_state: State
    delta_d: int
    first_is_optimal: bool
    """d(s_{t+1}) = d(s_t) - 1 after the first action: it is one of the expert's optimal choices"""


def search_plans(expert: Expert, state: State, first_actions: Sequence[str], horizon: int,
                 rng: np.random.Generator, noise_rate: float) -> list[SearchPlan]:
    """One `horizon`-step plan per first action from `state` (see the module docstring)."""
    task, start = expert.task, expert.distance(state)
    actions_of_task = all_actions(task.colors)
    plans = []
    for first in first_actions:
        current = next_state(task, state, first)
        first_is_optimal = expert.distance(current) == start - 1
        actions = [first]
        for _ in range(horizon - 1):
            noisy = rng.random() < noise_rate
            action = actions_of_task[int(rng.integers(len(actions_of_task)))] if noisy else expert.act(current)
            current = next_state(task, current, action)
            actions.append(action)
        plans.append(SearchPlan(actions, current, start - expert.distance(current), first_is_optimal))
    return plans


def search_plan_rows(traj: Trajectory, candidates: Sequence[Sequence[str]], history_len: int, horizon: int,
                     rng: np.random.Generator, noise_rate: float,
                     render: Callable[[State], np.ndarray]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(reflect rows, critic rows) of every step t of `traj`, one per first action in `candidates[t]`."""
    expert = Expert(traj.task)
    reflect, critic = [], []
    for t, row in enumerate(step_rows(traj, history_len)):
        for k, plan in enumerate(search_plans(expert, traj.states[t], candidates[t], horizon, rng, noise_rate)):
            ahead = {"plan": plan.actions, "future_state": state_json(plan.end_state), "delta_d": plan.delta_d}
            answer = plan.actions[0] if plan.first_is_optimal else traj.expert_actions[t]
            reflect.append({**row, **ahead, "path": k, "answer": answer})
            critic.append({
                "source": "search", "task_seed": row["task_seed"], "config": row["config"], "step": t,
                "task": row["task"], "state": row["state"], "goal_image": row["goal_image"], "image": row["image"],
                "future_image": encode_image(render(plan.end_state)), **ahead,
            })
    return reflect, critic
