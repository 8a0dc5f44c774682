import json

import numpy as np
import pytest

from vgmr.data import DEMO_KINDS, DataError, ImageDataset, check_params, collect_demos, decode_image, read_dataset
from vgmr.env import AssemblyEnv, Expert, State, Task, parse_action
from vgmr.env.rules import failed, transition
from vgmr.seeds import load_seeds

SEEDS = load_seeds("train")[:3]
# Small images and a high branch rate, so that few episodes show every kind of transition.
ARGS = dict(seeds=SEEDS, n_configs=2, image_size=32, shard_size=1, branch_rate=0.6, branch_failure_rate=0.5)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    manifest = collect_demos(out_dir=out, **ARGS)
    return out, manifest


def _frames(out, kind):
    return read_dataset(out / kind, kind, as_pandas=True)


def test_every_row_is_labelled_by_the_expert(demos):
    out, manifest = demos
    rows = _frames(out, "demos")
    assert manifest["rows"]["demos"] == len(rows) and manifest["shards"] == len(SEEDS)
    assert sorted(set(zip(rows.task_seed, rows.config))) == [(s, c) for s in sorted(SEEDS) for c in range(2)]
    for _, row in rows.iterrows():
        expert, state = Expert(Task.from_json(row.task)), State.from_dict(json.loads(row.state))
        assert row.expert_action == expert.act(state)
        assert row.distance == expert.distance(state)
        assert not row.failed
    assert manifest["params"]["retry_rate"] == 0.0 and manifest["params"]["kinds"] == list(DEMO_KINDS)


def test_episodes_are_whole_expert_plans_with_their_history(demos):
    out, _ = demos
    for _, episode in _frames(out, "demos").groupby(["task_seed", "config"]):
        task = Task.from_json(episode.task.iloc[0])
        plan = Expert(task).plan(State.initial(task))
        assert list(episode.step) == list(range(len(plan)))
        assert list(episode.expert_action) == list(episode.action) == plan
        assert list(episode.distance) == list(range(len(plan), 0, -1))
        for t, history in enumerate(episode.history):
            assert list(history) == plan[max(0, t - 8):t]


def test_noisy_demos_execute_mistakes_and_label_the_expert_at_every_state(tmp_path):
    collect_demos(out_dir=tmp_path, **{**ARGS, "noise_rate": 0.4})
    rows = _frames(tmp_path, "demos")
    assert (rows.action != rows.expert_action).any()
    for _, episode in rows.groupby(["task_seed", "config"]):
        task = Task.from_json(episode.task.iloc[0])
        expert, state = Expert(task), State.initial(task)
        for t, row in enumerate(episode.itertuples()):
            assert State.from_dict(json.loads(row.state)) == state  # the executed actions led here
            assert row.expert_action == expert.act(state) and list(row.history) == list(episode.action)[max(0, t - 8):t]
            state, _ = transition(task, state, parse_action(row.action, task.colors))
    sources = set(_frames(tmp_path, "dynamics").source)
    assert {"expert", "noise", "random"} <= sources
    with pytest.raises(ValueError, match="noise_rate=1.0"):
        collect_demos(out_dir=tmp_path, **{**ARGS, "noise_rate": 1.0})


def test_retries_insert_the_held_piece_and_the_next_row_labels_the_recovery(tmp_path):
    manifest = collect_demos(out_dir=tmp_path, **{**ARGS, "noise_rate": 0.4, "retry_rate": 0.9})
    rows, retries = _frames(tmp_path, "demos"), 0
    for _, episode in rows.groupby(["task_seed", "config"]):
        task = Task.from_json(episode.task.iloc[0])
        expert, steps = Expert(task), list(episode.itertuples())
        for row, after in zip(steps, steps[1:]):
            state = State.from_dict(json.loads(row.state))
            if state.held is None or row.action != f"insert {state.held}" or row.expert_action == row.action:
                continue
            retries += 1
            assert list(after.history)[-1] == row.action
            assert after.expert_action == expert.act(State.from_dict(json.loads(after.state)))
            if transition(task, state, parse_action(row.action, task.colors))[1] is not None:  # refused
                assert after.state == row.state and after.image == row.image
    assert retries > 0 and manifest["params"]["retry_rate"] == 0.9
    with pytest.raises(ValueError, match="retry_rate=1.0"):
        collect_demos(out_dir=tmp_path, **{**ARGS, "retry_rate": 1.0})


def test_a_subset_of_kinds_writes_those_alone_and_the_same_rows(demos, tmp_path):
    out, _ = demos
    manifest = collect_demos(out_dir=tmp_path, **ARGS, kinds=("demos",))
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == ["demos"] and set(manifest["rows"]) == {"demos"}
    assert _frames(tmp_path, "demos").equals(_frames(out, "demos")) and manifest["params"]["kinds"] == ["demos"]
    with pytest.raises(ValueError, match=r"kinds=\['images'\]; allowed"):
        collect_demos(out_dir=tmp_path, **ARGS, kinds=("images",))


def test_critic_rows_along_the_expert_trajectory(demos):
    out, _ = demos
    critic = _frames(out, "critic")
    assert set(critic.source) == {"demos"}
    for _, row in critic.iterrows():
        expert = Expert(Task.from_json(row.task))
        now, future = State.from_dict(json.loads(row.state)), State.from_dict(json.loads(row.future_state))
        assert row.delta_d == expert.distance(now) - expert.distance(future) == len(row.plan)
        assert 1 <= len(row.plan) <= 5


def test_dynamics_rows_follow_the_rules_and_show_invalid_and_failed_actions(demos):
    out, _ = demos
    dynamics = ImageDataset(out / "dynamics", "dynamics")
    sources, checked = set(), 0
    for row in dynamics:
        task = Task.from_json(row["task"])
        state, next_state = State.from_dict(json.loads(row["state"])), State.from_dict(json.loads(row["next_state"]))
        expected, error = transition(task, state, parse_action(row["action"], task.colors))
        assert row["valid"] == (error is None)
        if row["failed"]:
            expected = failed(state, parse_action(row["action"], task.colors))
        assert next_state == expected
        sources.add((row["source"], row["valid"], row["failed"]))
        if row["source"] == "random" and checked < 3:
            env = AssemblyEnv(task, image_size=32)
            np.testing.assert_array_equal(row["next_image"], env.render_state(next_state))
            np.testing.assert_array_equal(row["image"], env.render_state(state))
            env.close()
            checked += 1
    assert {("expert", True, False), ("random", False, False), ("random", True, True)} <= sources


def test_interrupted_collection_resumes_to_the_same_data(demos, tmp_path, capsys):
    reference, _ = demos
    assert collect_demos(out_dir=tmp_path, max_shards=1, **ARGS) is None
    assert not (tmp_path / "manifest.json").exists()
    first = tmp_path / "demos" / "shard-00000.parquet"
    written = first.stat().st_mtime_ns
    manifest = collect_demos(out_dir=tmp_path, **ARGS)
    assert first.stat().st_mtime_ns == written  # the finished shard was skipped
    for kind in ("demos", "critic", "dynamics"):
        assert read_dataset(tmp_path / kind, kind).equals(read_dataset(reference / kind, kind))
    assert collect_demos(out_dir=tmp_path, **ARGS) == manifest  # up to date: nothing redone
    assert first.stat().st_mtime_ns == written
    collect_demos(out_dir=tmp_path, **{**ARGS, "seeds": SEEDS[:1], "n_configs": 1})
    assert "removing" in capsys.readouterr().out  # other params: the old shards were stale
    assert sorted(p.name for p in (tmp_path / "demos").iterdir()) == ["shard-00000.parquet"]


def test_manifest_check_names_the_mismatch(demos, tmp_path):
    out, manifest = demos
    assert manifest["git_revision"] and check_params(out, image_size=32)["rows"] == manifest["rows"]
    with pytest.raises(DataError, match=r"manifest.json: image_size=32, but this run needs image_size=96"):
        check_params(out, image_size=96)
    with pytest.raises(DataError, match=r"manifest.json: no manifest"):
        check_params(tmp_path, image_size=96)


def test_stored_images_are_the_rendered_states(demos):
    out, _ = demos
    row = ImageDataset(out / "demos", "demos")[3]
    env = AssemblyEnv(Task.from_json(row["task"]), image_size=32)
    np.testing.assert_array_equal(row["image"], env.render_state(State.from_dict(json.loads(row["state"]))))
    obs, _ = env.reset()
    np.testing.assert_array_equal(row["goal_image"], obs["goal_image"])
    stored = read_dataset(out / "demos", "demos", columns=["image"]).column(0)[0].as_py()
    assert decode_image(stored).shape == (32, 32, 3)
    env.close()
