import json

import numpy as np

from vgmr.data import read_dataset
from vgmr.data.validity import board_rows, collect_boards
from vgmr.env import AssemblyEnv, State, generate_task


def test_every_state_with_an_empty_hand_has_a_held_piece_variant():
    env = AssemblyEnv(generate_task(3, level="medium"), image_size=32, max_steps=12)
    rows = board_rows(env, np.random.default_rng(0), noise_rate=0.5)
    env.close()
    episode = [r for r in rows if not r["variant"]]
    assert [r["step"] for r in episode] == list(range(len(episode)))
    for row in rows:
        state = State.from_dict(json.loads(row["state"]))
        if row["variant"]:  # the state before it, with an off-board piece in the hand
            before = State.from_dict(json.loads(episode[row["step"]]["state"]))
            assert before.held is None and state.held is not None and state.placements == before.placements
    empty = [r for r in episode if State.from_dict(json.loads(r["state"])).held is None]
    held_variants = [r for r in rows if r["variant"]]
    assert 0 < len(held_variants) <= len(empty)


def test_the_collection_resumes_to_the_same_rows(tmp_path):
    args = dict(seeds=[1, 2], n_configs=1, level="medium", image_size=32, max_steps=8, shard_size=1)
    collect_boards(out_dir=tmp_path / "a", **args)
    first = read_dataset(tmp_path / "a" / "boards", "boards", columns=["task_seed", "step", "variant", "state"])
    collect_boards(out_dir=tmp_path / "b", **args)
    (tmp_path / "b" / "boards" / "shard-00001.parquet").unlink()  # interrupted before its second shard
    (tmp_path / "b" / "manifest.json").unlink()
    collect_boards(out_dir=tmp_path / "b", **args)
    again = read_dataset(tmp_path / "b" / "boards", "boards", columns=["task_seed", "step", "variant", "state"])
    assert first.to_pylist() == again.to_pylist()
