"""Expert demonstrations on the train seeds, with the critic and dynamics data they give.

One episode per (task seed, configuration): the expert acts until the board is assembled
(or `max_steps`). Each episode yields

- `demos`: one row per step (goal image, current image, history, expert action, executed
  action, state, distance): the VLM's pre-training data;
- `critic`: (I_t, I_{t+H'}, I_g, Δd) along the trajectory (Δd = H' on clean demonstrations);
- `dynamics`: every executed transition, plus random-action branches.

Why branches: the planner's dynamics model imagines whatever the VLM proposes, which is
often not the expert's action and sometimes invalid; expert transitions alone would never
show it an invalid action (image unchanged) or a failure. So with probability
`branch_rate` per step, one other action is applied to s_t by the rules, without being
executed: half the time a valid non-expert action (the mistakes a trained policy makes),
half the time any well-formed action of the task (mostly invalid ones). A valid branch
fails with probability `branch_failure_rate` (a failed insert drops the piece lying).

Why noise (DART, Laskey et al. 2017): a policy cloned from clean expert trajectories has
never seen the state after its own mistake, nor an invalid action in its history, and it
learns that "insert C" follows "pick up C" from the history text alone. With probability
`noise_rate` per step the demonstrator executes such a non-expert action instead (drawn as
the branches are); every row is still labelled with the expert's action at its state, so
the noisy steps teach recovery. `noise_rate` = 0 keeps the demos clean expert trajectories.

Why retries: uniform noise almost never shows the mistake that ends most failed closed-loop
episodes. Holding a piece that cannot go in yet, the cloned policy tries to insert it, and
having never seen what follows a refused insert, it tries again until the episode runs out
(results/default/probes/trace_failures/: 3,322 of 3,328 actions after an invalid insert were
the same insert). With probability `retry_rate` per step, a demonstrator holding a piece that
the expert would not insert now tries to insert it anyway; the image does not change (or the
piece goes in where it must come out again) and the next row, labelled with the expert's
recovery, has that attempt in its history.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vgmr.data.io import encode_image
from vgmr.data.shards import Rows, collect_shards
from vgmr.data.trajectory import (
    Trajectory,
    critic_rows,
    dynamics_rows,
    episode_rng,
    run_episode,
    step_rows,
    transition_row,
)
from vgmr.env import Action, AssemblyEnv, State, Task, all_actions, generate_task, parse_action
from vgmr.env.rules import failed, transition

DEMO_KINDS = ("demos", "critic", "dynamics")


def collect_demos(
    seeds: Sequence[int],
    n_configs: int,
    out_dir: str | Path,
    level: str = "hard",
    image_size: int = 96,
    history_len: int = 8,
    horizon: int = 5,
    shard_size: int = 20,
    failure_rate: float = 0.0,
    branch_rate: float = 0.25,
    branch_failure_rate: float = 0.1,
    max_steps: int = 50,
    noise_rate: float = 0.0,
    retry_rate: float = 0.0,
    seed: int = 0,
    max_shards: int | None = None,
    kinds: Sequence[str] = DEMO_KINDS,
) -> dict[str, Any] | None:
    """Expert rollouts of `seeds` x configurations 0..n_configs-1 into `out_dir/<kind>/`, for
    each of `kinds` (a subset of DEMO_KINDS: a consumer of the demos alone skips the rest).

    Resumable (see `vgmr.data.shards`); returns the manifest, or None when `max_shards`
    stopped it before the end. `seed` drives the failure draws, the noise and the branches.
    """
    if not kinds or set(kinds) - set(DEMO_KINDS):
        raise ValueError(f"kinds={list(kinds)}; allowed: a non-empty subset of {list(DEMO_KINDS)}")
    if n_configs < 1 or shard_size < 1:
        raise ValueError(f"n_configs={n_configs}, shard_size={shard_size}; allowed: both >= 1")
    for name, rate in (("noise_rate", noise_rate), ("retry_rate", retry_rate)):
        if not 0.0 <= rate < 1.0:
            raise ValueError(f"{name}={rate}; allowed: 0 <= {name} < 1")
    params = {
        "stage": "demos", "seeds": [int(s) for s in seeds], "n_configs": n_configs, "level": level,
        "image_size": image_size, "history_len": history_len, "horizon": horizon, "failure_rate": failure_rate,
        "branch_rate": branch_rate, "branch_failure_rate": branch_failure_rate, "max_steps": max_steps,
        "noise_rate": noise_rate, "retry_rate": retry_rate, "kinds": list(kinds), "seed": seed,
    }

    def collect_task(task_seed: int) -> Rows:
        rows: Rows = {kind: [] for kind in kinds}
        for config in range(n_configs):
            env = AssemblyEnv(generate_task(task_seed, level, config), image_size=image_size,
                              failure_rate=failure_rate, max_steps=max_steps)
            rng = episode_rng(seed, task_seed, config)
            # Its own stream, so that the branches draw the same with and without noise.
            noise_rng = np.random.default_rng([seed, task_seed, config, 1])
            # And retries their own, so that the noise draws the same with and without them.
            retry_rng = np.random.default_rng([seed, task_seed, config, 2])

            def choose(obs: dict, history: list[str], expert_action: str) -> tuple[str, None, bool]:
                noisy, any_action, pick = noise_rng.random() < noise_rate, noise_rng.random() < 0.5, noise_rng.random()
                state, retry = env.get_state(), retry_rng.random() < retry_rate
                insert = None if state.held is None else str(Action("insert", state.held))
                if retry and insert not in (None, expert_action):
                    return insert, None, False
                if not noisy:
                    return expert_action, None, False
                return non_expert_action(env.task, state, expert_action, any_action, pick), None, False

            traj = run_episode(env, choose, reset_seed=int(rng.integers(2**31)))
            if "demos" in rows:
                rows["demos"] += [{**row, "action": traj.actions[t], "failed": traj.failed[t]}
                                  for t, row in enumerate(step_rows(traj, history_len))]
            if "critic" in rows:
                rows["critic"] += critic_rows(traj, horizon, source="demos")
            if "dynamics" in rows:  # branches draw from rng after the episode, so they cannot shift it
                rows["dynamics"] += dynamics_rows(traj) + branch_rows(env, traj, rng, branch_rate, branch_failure_rate)
            env.close()
        return rows

    return collect_shards(out_dir, params, list(seeds), shard_size, kinds, collect_task,
                          desc="expert demos", max_shards=max_shards)


def non_expert_action(task: Task, state: State, expert_action: str, any_action: bool, pick: float) -> str:
    """A valid action other than the expert's (a mistake a trained policy makes) or, when
    `any_action` (or no such action exists), any well-formed action of the task (mostly
    invalid ones); `pick` in [0, 1) chooses within the pool."""
    actions = all_actions(task.colors)
    mistakes = [a for a in actions if a != expert_action
                and transition(task, state, parse_action(a, task.colors))[1] is None]
    pool = actions if any_action or not mistakes else mistakes
    return pool[int(pick * len(pool))]


def branch_rows(env: AssemblyEnv, traj: Trajectory, rng: np.random.Generator, rate: float,
                failure_rate: float) -> list[dict[str, Any]]:
    """Random-action transitions from the trajectory's states (not executed; see the module doc)."""
    task, rows = traj.task, []
    task_json = task.to_json()
    for t in range(traj.length):
        # Every draw happens at every step, so the stream does not depend on the outcomes.
        branch, any_action, fail = rng.random() < rate, rng.random() < 0.5, rng.random() < failure_rate
        pick = rng.random()
        if not branch:
            continue
        state = traj.states[t]
        action = non_expert_action(task, state, traj.expert_actions[t], any_action, pick)
        next_state, error = transition(task, state, parse_action(action, task.colors))
        valid = error is None
        did_fail = valid and fail
        if did_fail:
            next_state = failed(state, parse_action(action, task.colors))
        next_image = traj.images[t] if next_state == state else encode_image(env.render_state(next_state))
        rows.append(transition_row(task, task_json, t, state, traj.images[t], action, next_state, next_image,
                                   valid, did_fail, "random"))
    return rows
