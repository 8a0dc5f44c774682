"""One episode as a `Trajectory`, and the dataset rows every kind derives from it.

Demos and post-training rollouts run the same loop (`run_episode`); they differ only in
who chooses the executed action. Labels are computed after the episode ends, from the
stored states, which is Algorithm 1's relabelling: Δd_t^(H) = d(s_t) - d(s_{t+H'}) with
H' = min(H, T - t), so plans near the end are cut at the episode's end.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgmr.data.io import encode_image
from vgmr.env import AssemblyEnv, State, Task

# (obs, executed history, expert action) -> (executed action, learner action or None, from learner)
Chooser = Callable[[dict[str, Any], list[str], str], tuple[str, "str | None", bool]]


@dataclass
class Trajectory:
    """An episode of T executed actions: T + 1 states and images, T actions."""

    task: Task
    """the task (its seed and config identify the episode)"""
    goal_image: bytes
    """I_g as PNG"""
    states: list[State] = field(default_factory=list)
    """s_0 .. s_T"""
    images: list[bytes] = field(default_factory=list)
    """I_0 .. I_T as PNG"""
    distances: list[int] = field(default_factory=list)
    """d(s_0) .. d(s_T), the expert's distance to the goal"""
    actions: list[str] = field(default_factory=list)
    """a_0 .. a_{T-1}, the executed actions"""
    expert_actions: list[str] = field(default_factory=list)
    """a*_0 .. a*_{T-1} = Expert.act(s_t)"""
    learner_actions: list[str | None] = field(default_factory=list)
    """a^L_t, the policy's proposal (None in expert demos)"""
    from_learner: list[bool] = field(default_factory=list)
    """whether a_t is the learner's action"""
    valid: list[bool] = field(default_factory=list)
    """whether a_t parsed and its preconditions held"""
    failed: list[bool] = field(default_factory=list)
    """whether a_t was valid but failed"""

    @property
    def length(self) -> int:
        return len(self.actions)


def run_episode(env: AssemblyEnv, choose: Chooser, reset_seed: int) -> Trajectory:
    """Roll `env` out until it terminates or truncates, `choose` picking each action."""
    obs, info = env.reset(seed=reset_seed)
    traj = Trajectory(env.task, encode_image(obs["goal_image"]))
    frames = [obs["image"]]
    traj.states.append(env.get_state())
    traj.distances.append(info["distance"])
    done = False
    while not done:
        expert_action = env.expert.act(env.get_state())
        action, learner_action, from_learner = choose(obs, list(traj.actions), expert_action)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        frames.append(obs["image"])
        traj.states.append(env.get_state())
        traj.distances.append(info["distance"])
        traj.actions.append(action)
        traj.expert_actions.append(expert_action)
        traj.learner_actions.append(learner_action)
        traj.from_learner.append(from_learner)
        traj.valid.append(info["valid"])
        traj.failed.append(info["failed"])
    # Encode once: the same frame appears in several kinds of rows.
    traj.images = [encode_image(frame) for frame in frames]
    return traj


def state_json(state: State) -> str:
    # No sort_keys: the order of "pieces" is the task's order, which State.from_dict keeps.
    return json.dumps(state.to_dict())


def step_rows(traj: Trajectory, history_len: int) -> list[dict[str, Any]]:
    """The `COMMON` columns for every step t < T."""
    task_json = traj.task.to_json()
    return [
        {
            "task_seed": traj.task.seed, "config": traj.task.config, "step": t, "task": task_json,
            "state": state_json(traj.states[t]), "goal_image": traj.goal_image, "image": traj.images[t],
            "history": traj.actions[max(0, t - history_len):t], "expert_action": traj.expert_actions[t],
            "distance": traj.distances[t],
        }
        for t in range(traj.length)
    ]


def future(traj: Trajectory, t: int, horizon: int) -> dict[str, Any]:
    """Plan a_{t:t+H'-1}, future state and image, and Δd for step t (H' cut at the end)."""
    end = min(t + horizon, traj.length)
    return {
        "plan": traj.actions[t:end], "future_state": state_json(traj.states[end]),
        "future_image": traj.images[end], "delta_d": traj.distances[t] - traj.distances[end],
    }


def reflect_image_rows(traj: Trajectory, history_len: int, horizon: int) -> list[dict[str, Any]]:
    """ReflectVLM's reflect rows: the executed plan from every step t and its future image."""
    rows = []
    for t, row in enumerate(step_rows(traj, history_len)):
        ahead = future(traj, t, horizon)
        del ahead["delta_d"]
        rows.append({**row, **ahead})
    return rows


def critic_rows(traj: Trajectory, horizon: int, source: str) -> list[dict[str, Any]]:
    """(I_t, I_{t+H'}, I_g) -> Δd for every step t < T."""
    task_json = traj.task.to_json()
    return [
        {
            "source": source, "task_seed": traj.task.seed, "config": traj.task.config, "step": t,
            "task": task_json, "state": state_json(traj.states[t]), "goal_image": traj.goal_image,
            "image": traj.images[t], **future(traj, t, horizon),
        }
        for t in range(traj.length)
    ]


def dynamics_rows(traj: Trajectory) -> list[dict[str, Any]]:
    """The executed transitions (I_t, a_t, I_{t+1}), invalid and failed ones included."""
    task_json = traj.task.to_json()
    return [
        transition_row(traj.task, task_json, t, traj.states[t], traj.images[t], traj.actions[t],
                       traj.states[t + 1], traj.images[t + 1], traj.valid[t], traj.failed[t], _source(traj, t))
        for t in range(traj.length)
    ]


def _source(traj: Trajectory, t: int) -> str:
    if traj.from_learner[t]:
        return "learner"
    return "expert" if traj.actions[t] == traj.expert_actions[t] else "noise"


def transition_row(task: Task, task_json: str, t: int, state: State, image: bytes, action: str,
                   next_state: State, next_image: bytes, valid: bool, failed: bool, source: str) -> dict[str, Any]:
    return {
        "source": source, "task_seed": task.seed, "config": task.config, "step": t, "task": task_json,
        "state": state_json(state), "image": image, "action": action, "next_state": state_json(next_state),
        "next_image": next_image, "valid": bool(valid), "failed": bool(failed),
    }


def episode_rng(seed: int, task_seed: int, config: int) -> np.random.Generator:
    """The generator of one episode: a function of the run seed and the episode alone, so
    that a resumed collection draws exactly what an uninterrupted one would."""
    return np.random.default_rng([seed, task_seed, config])
