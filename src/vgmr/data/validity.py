"""Boards for the validity model: which states a policy meets where the env refuses what it proposes.

Noisy expert episodes (a non-expert action with probability `noise_rate` per step, drawn as the
demos' noise is) wander off the expert's path. The expert never picks up a piece that cannot go
in yet, nor one whose successor is in the way, and a noisy step is mostly followed by the
expert's recovery, so such a piece is rarely in the hand of a stored state; yet holding it is
where a cloned policy tries an insertion the env refuses. So beside every state with an empty
hand the collection stores the same board with a random off-board piece in the hand (a
`variant`). Rows hold only states and images: the labels, the rules' verdict on every action,
are computed when training reads them (`vgmr.models.validity.action_validity`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vgmr.data.demos import non_expert_action
from vgmr.data.io import encode_image
from vgmr.data.shards import Rows, collect_shards
from vgmr.data.trajectory import episode_rng, state_json
from vgmr.env import AssemblyEnv, State, generate_task


def board_rows(env: AssemblyEnv, rng: np.random.Generator, noise_rate: float) -> list[dict[str, Any]]:
    """The states of one noisy expert episode of `env` (reset first), each with its held-piece variant."""
    task = env.task
    obs, _ = env.reset(seed=0)
    task_json, goal = task.to_json(), encode_image(obs["goal_image"])
    rows, done, t = [], False, 0

    def row(state: State, image: np.ndarray, variant: bool) -> dict[str, Any]:
        return {"task_seed": task.seed, "config": task.config, "step": t, "variant": variant, "task": task_json,
                "state": state_json(state), "goal_image": goal, "image": encode_image(image)}

    while not done:
        state = env.get_state()
        rows.append(row(state, obs["image"], False))
        # Every draw happens at every step, so that the stream does not depend on the states.
        noisy, any_action, pick, held = rng.random() < noise_rate, rng.random() < 0.5, rng.random(), rng.random()
        off_board = [c for c, placement in state.placements if placement != "inserted"]
        if state.held is None and off_board:
            variant = State(state.placements, off_board[int(held * len(off_board))])
            rows.append(row(variant, env.render_state(variant), True))
        expert_action = env.expert.act(state)
        action = non_expert_action(task, state, expert_action, any_action, pick) if noisy else expert_action
        obs, _, terminated, truncated, _ = env.step(action)
        done, t = terminated or truncated, t + 1
    return rows


def collect_boards(seeds: Sequence[int], n_configs: int, out_dir: str | Path, level: str = "hard",
                   image_size: int = 96, noise_rate: float = 0.5, max_steps: int = 50, shard_size: int = 20,
                   seed: int = 0) -> dict[str, Any] | None:
    """`board_rows` of `seeds` x configurations 0..n_configs-1 into `out_dir/boards/` (resumable, see
    `vgmr.data.shards`); the manifest."""
    if not 0.0 <= noise_rate < 1.0:
        raise ValueError(f"noise_rate={noise_rate}; allowed: 0 <= noise_rate < 1")
    params = {"stage": "boards", "seeds": [int(s) for s in seeds], "n_configs": n_configs, "level": level,
              "image_size": image_size, "noise_rate": noise_rate, "max_steps": max_steps, "seed": seed}

    def collect_task(task_seed: int) -> Rows:
        rows = []
        for config in range(n_configs):
            env = AssemblyEnv(generate_task(task_seed, level, config), image_size=image_size, max_steps=max_steps)
            rows += board_rows(env, episode_rng(seed, task_seed, config), noise_rate)
            env.close()
        return {"boards": rows}

    return collect_shards(out_dir, params, seeds, shard_size, ["boards"], collect_task, "validity boards")
