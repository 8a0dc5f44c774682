import json

import numpy as np

from vgmr.data import ImageDataset, load_manifest
from vgmr.data.gate_boards import collect_gate_boards
from vgmr.env import AssemblyEnv, State, generate_task
from vgmr.training.vision import PerceptionExamples


def test_each_board_gives_its_initial_state_with_the_goal_image(tmp_path):
    collect_gate_boards([5, 7], tmp_path, level="medium", image_size=32, shard_size=1)
    rows = ImageDataset(tmp_path / "boards", "boards")
    assert [rows[i]["task_seed"] for i in range(len(rows))] == [5, 7]
    env = AssemblyEnv(generate_task(7, "medium", 0), image_size=32)
    obs, _ = env.reset(seed=0)
    row = rows[1]
    assert (row["step"], row["config"], row["variant"]) == (0, 0, False)
    assert State.from_dict(json.loads(row["state"])) == env.get_state()
    np.testing.assert_array_equal(row["goal_image"], obs["goal_image"])
    np.testing.assert_array_equal(row["image"], obs["image"])
    env.close()
    assert load_manifest(tmp_path)["rows"] == {"boards": 2}


def test_the_perception_head_reads_the_boards_with_their_labels(tmp_path):
    collect_gate_boards([5], tmp_path, level="medium", image_size=32)
    example = PerceptionExamples(tmp_path / "boards", kind="boards")[0]
    task = generate_task(5, "medium", 0)
    known = example["before"][example["before"] >= 0]
    assert set(example) == {"goal_image", "image", "before", "placement", "blocking"}
    assert len(known) == len(task.colors) * (len(task.colors) - 1) and 0 < known.sum() < len(known)
