"""BC, ReflectVLM and MCTS behind the shared agent interface, on tiny untrained VLMs."""

import pytest

from vgmr.agents import BCAgent, RandomAgent
from vgmr.agents.mcts import MCTSAgent
from vgmr.agents.reflectvlm import ReflectVLMAgent
from vgmr.config import load_config
from vgmr.env import AssemblyEnv, Task, all_actions, parse_action
from vgmr.models import VLMPolicy
from vgmr.models.dynamics import DiffusionDynamics, SimDynamics

TASK = Task.from_dict({
    "pieces": [{"color": "red", "kind": "beam"}, {"color": "blue", "kind": "beam"}],
    "dependencies": [["red", "blue"]],
    "initial": {"red": "upright", "blue": "inserted"},
})


@pytest.fixture(scope="module")
def setting():
    cfg = load_config("smoke")
    env = AssemblyEnv(TASK, config=cfg.env)
    obs, _ = env.reset(seed=0)
    obs = {**obs, "colors": list(TASK.colors), "task": TASK, "state": env.get_state()}
    return cfg, env, obs, VLMPolicy(cfg.vlm, seed=0)


def test_bc_and_random_give_well_formed_actions(setting):
    cfg, env, obs, policy = setting
    for agent in (BCAgent(policy), RandomAgent(seed=0)):
        action, info = agent.act(obs, [])
        parse_action(action, TASK.colors)
        assert info["final"] == action and not info["reflected"]


@pytest.mark.parametrize("kind", ["sim", "diffusion"])
def test_reflectvlm_reflects_on_one_greedy_future(setting, kind):
    cfg, env, obs, policy = setting
    dynamics = SimDynamics(env) if kind == "sim" else DiffusionDynamics(cfg.dynamics)
    action, info = ReflectVLMAgent(policy, dynamics, horizon=2).act(obs, [])
    parse_action(action, TASK.colors)
    assert info["reflected"] and len(info["plans"]) == 1 and len(info["plans"][0]) == 2


def test_mcts_with_the_expert_value_finds_the_unblocking_move(setting):
    cfg, env, obs, policy = setting
    agent = MCTSAgent(policy, simulations=40, exploration=0.1, top_k=len(all_actions(TASK.colors)))
    action, info = agent.act(obs, [])
    assert action == "pick up blue"
    assert sum(info["visits"].values()) == 40


REFUSED = "insert red"  # nothing is held: the env refuses it and the image stays


def _propose_refused_first(policy, monkeypatch):
    """Every proposal puts the refused insertion first and a valid action second."""
    from vgmr.models import Proposal

    monkeypatch.setattr(policy, "propose", lambda contexts, width=None: [
        Proposal([REFUSED, "pick up blue"][:width or 2], [-0.1, -2.0][:width or 2]) for _ in contexts])


def _refused_once(agent, env, obs):
    """Act once (the refused insertion), step the env; the observation after it, whose image is unchanged."""
    env.reset(seed=0)
    first, _ = agent.act(obs, [])
    after, *_ = env.step(first)
    assert first == REFUSED and (after["image"] == obs["image"]).all()
    return {**obs, "image": after["image"]}


@pytest.mark.parametrize("avoid", [True, False])
def test_bc_avoids_an_action_this_image_refused_only_with_the_memory(setting, monkeypatch, avoid):
    cfg, env, obs, policy = setting
    _propose_refused_first(policy, monkeypatch)
    agent = BCAgent(policy, avoid_refused=avoid, width=2)
    action, info = agent.act(_refused_once(agent, env, obs), [REFUSED])
    assert action == ("pick up blue" if avoid else REFUSED) and info["proposed"] == REFUSED
    assert info.get("avoided") == (REFUSED if avoid else None)


class _Recording(SimDynamics):
    """The simulator's dynamics, keeping the actions it was asked to imagine."""

    def __init__(self, env):
        super().__init__(env)
        self.asked: list[str] = []

    def imagine(self, images, actions, states=None, generator=None, goal_images=None):
        self.asked += list(actions)
        return super().imagine(images, actions, states, generator, goal_images)


@pytest.mark.parametrize("avoid", [True, False])
def test_reflectvlm_plans_from_an_action_this_image_did_not_refuse_with_the_memory(setting, monkeypatch, avoid):
    cfg, env, obs, policy = setting
    _propose_refused_first(policy, monkeypatch)  # the reflected answer repeats the refused insertion too
    agent = ReflectVLMAgent(policy, SimDynamics(env), horizon=2, avoid_refused=avoid, width=2)
    action, info = agent.act(_refused_once(agent, env, obs), [REFUSED])
    assert info["plans"][0][0] == ("pick up blue" if avoid else REFUSED)
    assert action == ("pick up blue" if avoid else REFUSED) and info.get("avoided") == (REFUSED if avoid else None)


@pytest.mark.parametrize("replay", [True, False])
def test_reflectvlm_replays_what_the_episode_showed_with_the_memory(setting, monkeypatch, replay):
    cfg, env, obs, policy = setting
    _propose_refused_first(policy, monkeypatch)
    dynamics = _Recording(env)
    agent = ReflectVLMAgent(policy, dynamics, horizon=2, replay_observed=replay)
    later = _refused_once(agent, env, obs)
    dynamics.asked.clear()
    agent.act(later, [REFUSED])
    # the plan repeats the insertion at the image it left unchanged: seen, so replayed at both depths
    assert dynamics.asked == ([] if replay else [REFUSED, REFUSED])
