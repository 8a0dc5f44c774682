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
