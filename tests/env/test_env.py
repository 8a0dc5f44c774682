import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from vgmr.config import load_config
from vgmr.env import AssemblyEnv, Expert, State, Task, generate_task


@pytest.fixture(scope="module")
def env():
    env = AssemblyEnv(generate_task(0), image_size=64)
    yield env
    env.close()


def test_passes_gymnasium_env_checker(env):
    check_env(env, skip_render_check=True)


def test_observations_are_uint8_images(env):
    obs, info = env.reset(seed=0)
    assert obs["image"].shape == obs["goal_image"].shape == (64, 64, 3)
    assert obs["image"].dtype == np.uint8
    assert info["distance"] == Expert(env.task).distance(env.get_state())


def test_bad_actions_are_invalid_steps_not_exceptions(env):
    env.reset(seed=0)
    before = env.get_state()
    for text in ["pick up magenta", "pick up", "jump red", "pick up red blue", "", "insert"]:
        _, reward, terminated, _, info = env.step(text)
        assert not info["valid"] and info["error"] and reward == 0 and not terminated
        assert env.get_state() == before


def test_expert_episode_terminates_with_reward_on_success(env):
    obs, _ = env.reset(seed=0)
    expert = Expert(env.task)
    for _ in range(50):
        obs, reward, terminated, truncated, info = env.step(expert.act(env.get_state()))
        if terminated:
            break
    assert terminated and reward == 1.0 and info["success"] and env.is_success()
    assert all(p == "inserted" for _, p in env.get_state().placements)
    assert np.array_equal(obs["image"], env.render_state(env.get_state()))


def rollout(task, seed, actions, failure_rate):
    env = AssemblyEnv(task, image_size=32, failure_rate=failure_rate)
    env.reset(seed=seed)
    trace = [(env.step(a)[4]["failed"], env.get_state()) for a in actions]
    env.close()
    return trace


def test_failures_replay_exactly_from_the_reset_seed():
    task = generate_task(5)
    actions = Expert(task).plan(State.initial(task))
    first = rollout(task, 1, actions, 0.3)
    assert first == rollout(task, 1, actions, 0.3)
    assert any(f for f, _ in first)
    assert first != rollout(task, 2, actions, 0.3)


def test_get_and_set_state_round_trip(env):
    env.reset(seed=0)
    env.step(Expert(env.task).act(env.get_state()))
    saved = env.get_state()
    image = env.render()
    env.reset(seed=0)
    env.set_state(saved.to_dict())
    assert env.get_state() == saved and np.array_equal(env.render(), image)


def test_images_show_each_placement():
    task = Task.from_dict({
        "pieces": [{"color": "red", "kind": "beam"}, {"color": "blue", "kind": "nail"}],
        "dependencies": [["red", "blue"]],
        "initial": {"red": "upright", "blue": "upright"},
    })
    env = AssemblyEnv(task, config=load_config("default").env)
    states = [
        State((("red", "inserted"), ("blue", "upright"))),
        State((("red", "upright"), ("blue", "upright"))),
        State((("red", "lying"), ("blue", "upright"))),
        State((("red", "lying"), ("blue", "upright")), "red"),
    ]
    images = [env.render_state(s).astype(int) for s in states]
    for i in range(len(images)):
        for j in range(i + 1, len(images)):
            assert np.abs(images[i] - images[j]).sum(-1).max() > 100, (states[i], states[j])
    env.close()


def test_bad_settings_are_clear_errors():
    with pytest.raises(ValueError, match="failure_rate"):
        AssemblyEnv(generate_task(0), failure_rate=1.5)
    with pytest.raises(ValueError, match="image_size"):
        AssemblyEnv(generate_task(0), image_size=512)
