import json
import zlib

import numpy as np
import pytest

from vgmr.data import ImageDataset, collect_rollouts, read_dataset
from vgmr.env import AssemblyEnv, Expert, State, Task, all_actions
from vgmr.env.rules import next_state
from vgmr.seeds import load_seeds

SEEDS = load_seeds("train")[:2]
H, K = 5, 3
ARGS = dict(seeds=SEEDS, n_configs=2, image_size=32, shard_size=1, horizon=H, failure_rate=0.1, max_steps=30,
            num_paths=K)


class HashPolicy:
    """A stand-in learner: a fixed function of what it sees (so resumed runs repeat it),
    mostly the expert's action when it is told the expert, else any well-formed action."""

    def __init__(self, fail_after: int | None = None):
        self.calls, self.fail_after = 0, fail_after

    def candidates(self, obs, history, k):
        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise KeyboardInterrupt("simulated interruption")
        assert obs["image"].shape == obs["goal_image"].shape == (32, 32, 3)
        actions = all_actions(obs["colors"])
        first = zlib.crc32(obs["image"].tobytes() + bytes(len(history))) % len(actions)
        return [actions[(first + i) % len(actions)] for i in range(k)]


@pytest.fixture(scope="module")
def rollouts(tmp_path_factory):
    out = tmp_path_factory.mktemp("rollouts")
    manifest = collect_rollouts(HashPolicy(), out_dir=out, p_learner=0.5, **ARGS)
    return out, manifest


def _frames(out, kind):
    return read_dataset(out / kind, kind, as_pandas=True)


def test_propose_rows_mix_learner_and_expert_actions(rollouts):
    out, manifest = rollouts
    propose = _frames(out, "propose")
    assert manifest["rows"]["propose"] == len(propose)
    assert 0 < propose.from_learner.mean() < 1
    for _, row in propose.iterrows():
        expert, state = Expert(Task.from_json(row.task)), State.from_dict(json.loads(row.state))
        assert row.expert_action == expert.act(state) and row.distance == expert.distance(state)
        assert row.action == (row.learner_action if row.from_learner else row.expert_action)
    assert propose.groupby(["task_seed", "config"]).step.max().max() < 30  # max_steps cuts episodes


def test_reflect_rows_are_k_search_plans_per_step_with_their_true_delta_d(rollouts):
    out, _ = rollouts
    propose, reflect = _frames(out, "propose"), _frames(out, "reflect")
    assert len(reflect) == K * len(propose)
    assert (reflect.delta_d <= 0).any() and (reflect.delta_d == H).any()
    steps = propose.set_index(["task_seed", "config", "step"])
    for _, row in reflect.iterrows():
        task = Task.from_json(row.task)
        expert, all_of_task = Expert(task), all_actions(task.colors)
        now, future = State.from_dict(json.loads(row.state)), State.from_dict(json.loads(row.future_state))
        plan = list(row.plan)
        assert len(plan) == H and row.delta_d == expert.distance(now) - expert.distance(future)
        state = now
        for action in plan:  # the plan reaches future_state by the rules
            state = next_state(task, state, action)
        assert state == future
        learner = steps.loc[(row.task_seed, row.config, row.step)].learner_action
        assert plan[0] == all_of_task[(all_of_task.index(learner) + row.path) % len(all_of_task)]
        optimal = expert.distance(next_state(task, now, plan[0])) == expert.distance(now) - 1
        assert row.answer == (plan[0] if optimal else row.expert_action)
    assert (reflect.answer != reflect.plan.map(lambda p: p[0])).any()


def test_reflectvlm_rows_carry_the_rendered_future_image(rollouts):
    out, _ = rollouts
    propose, images = _frames(out, "propose"), ImageDataset(out / "reflect_image", "reflect_image")
    assert len(images) == len(propose)
    for key, episode in propose.groupby(["task_seed", "config"]):
        executed, length = list(episode.action), len(episode)
        frame = _frames(out, "reflect_image")
        plans = frame[(frame.task_seed == key[0]) & (frame.config == key[1])].sort_values("step")
        for t, plan in enumerate(plans.plan):
            assert list(plan) == executed[t:t + H] and len(plan) == min(H, length - t)  # cut at the end
    envs = {}
    for index in range(0, len(images), 7):
        row = images[index]
        key = row["task_seed"], row["config"]  # the configuration moves the table places too
        if key not in envs:
            envs[key] = AssemblyEnv(Task.from_json(row["task"]), image_size=32)
        rendered = envs[key].render_state(State.from_dict(json.loads(row["future_state"])))
        np.testing.assert_array_equal(row["future_image"], rendered)
    for env in envs.values():
        env.close()


def test_critic_and_dynamics_rows_match_the_trajectory(rollouts):
    out, _ = rollouts
    critic, reflect, dynamics = _frames(out, "critic"), _frames(out, "reflect"), _frames(out, "dynamics")
    executed, searched = critic[critic.source == "rollouts"], critic[critic.source == "search"]
    assert len(executed) + len(searched) == len(critic)
    assert list(executed.future_state) == list(_frames(out, "reflect_image").future_state)
    assert list(searched.delta_d) == list(reflect.delta_d) and list(searched.future_state) == list(reflect.future_state)
    assert set(dynamics.source) == {"learner", "expert"} and len(dynamics) == len(executed)
    assert not dynamics.valid.all() and dynamics.failed.any()
    rows = ImageDataset(out / "critic", "critic")
    first = searched.index[0]
    env = AssemblyEnv(Task.from_json(rows[first]["task"]), image_size=32)
    for index in searched.index[searched.task == searched.task[first]][::5]:  # the plan's end state, rendered
        row = rows[index]
        future = State.from_dict(json.loads(row["future_state"]))
        np.testing.assert_array_equal(row["future_image"], env.render_state(future))
    env.close()


def test_p_learner_zero_executes_the_expert_trajectory(tmp_path):
    collect_rollouts(HashPolicy(), out_dir=tmp_path, p_learner=0.0, **{**ARGS, "failure_rate": 0.0})
    propose = _frames(tmp_path, "propose")
    assert not propose.from_learner.any() and (propose.action == propose.expert_action).all()
    for _, episode in propose.groupby(["task_seed", "config"]):
        task = Task.from_json(episode.task.iloc[0])
        assert list(episode.action) == Expert(task).plan(State.initial(task))
    critic = _frames(tmp_path, "critic")
    executed = critic[critic.source == "rollouts"]
    assert (executed.delta_d == executed.plan.map(len)).all()  # expert plans gain one step per action


def test_interrupted_rollouts_resume_to_the_same_data(rollouts, tmp_path):
    reference, _ = rollouts
    with pytest.raises(KeyboardInterrupt):
        collect_rollouts(HashPolicy(fail_after=60), out_dir=tmp_path, p_learner=0.5, **ARGS)
    done = sorted((tmp_path / "propose").glob("shard-*.parquet"))
    assert len(done) == 1 and not (tmp_path / "manifest.json").exists()
    collect_rollouts(HashPolicy(), out_dir=tmp_path, p_learner=0.5, **ARGS)
    for kind in ("propose", "reflect", "reflect_image", "critic", "dynamics"):
        assert read_dataset(tmp_path / kind, kind).equals(read_dataset(reference / kind, kind)), kind


def test_bad_arguments_are_named(tmp_path):
    with pytest.raises(ValueError, match="p_learner=1.5; allowed"):
        collect_rollouts(HashPolicy(), out_dir=tmp_path, p_learner=1.5, **ARGS)
