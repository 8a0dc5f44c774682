"""Boards for the gate's perception head: one state of many boards, for their goal images.

The refusal gate asks a perception head whether the goal's order allows an insertion or a
pick-up. After the vision stage, on 1,800 boards, that head reads 77 % of held-out boards'
dependency pairs; more epochs on the same boards did not help, and 10,000 more boards, one
state each, raised it to 84 % (experiments/gate_perception/run.py). A goal image is one per
board, so what the order needs is boards, not more states of the same ones. Each row is the
initial state of configuration 0, in the validity boards' columns (`boards`: step 0, no variant).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vgmr.data.io import encode_image
from vgmr.data.shards import collect_shards
from vgmr.data.trajectory import state_json
from vgmr.env import AssemblyEnv, generate_task

FIRST_SEED = 2000
"""the gate's boards are the task seeds from here up that no file of seeds/ lists (seeds/train.txt ends below it)"""


def initial_board_row(task_seed: int, level: str, image_size: int) -> dict[str, Any]:
    """The goal image and initial state of task `task_seed`, configuration 0."""
    # Every board is a new MuJoCo model, so each row builds its env (about 50 ms).
    env = AssemblyEnv(generate_task(task_seed, level, 0), image_size=image_size)
    obs, _ = env.reset(seed=0)
    row = {"task_seed": task_seed, "config": 0, "step": 0, "variant": False, "task": env.task.to_json(),
           "state": state_json(env.get_state()), "goal_image": encode_image(obs["goal_image"]),
           "image": encode_image(obs["image"])}
    env.close()
    return row


def collect_gate_boards(seeds: Sequence[int], out_dir: str | Path, level: str = "hard", image_size: int = 96,
                        shard_size: int = 20) -> dict[str, Any] | None:
    """`initial_board_row` of every seed into `out_dir/boards/` (resumable, see `vgmr.data.shards`); the manifest."""
    params = {"stage": "gate_boards", "seeds": [int(s) for s in seeds], "level": level, "image_size": image_size}
    return collect_shards(out_dir, params, seeds, shard_size, ["boards"],
                          lambda task_seed: {"boards": [initial_board_row(task_seed, level, image_size)]},
                          "gate boards")
