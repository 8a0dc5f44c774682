"""Walking one episode by hand: each step explained as the planner sees it, then taken."""

import dataclasses

import pytest

from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.config import PlannerConfig, load_config
from vgmr.evaluation.explore import EpisodeWalk, paths_table
from vgmr.models import VLMPolicy
from vgmr.models.dynamics import SimDynamics


@pytest.fixture(scope="module")
def walk():
    cfg = load_config("smoke")
    planner = PlannerConfig(num_paths=2, beam_width=1, horizon=1, value="oracle", use_trigger=False)
    agent = ValueGuidedAgent(VLMPolicy(cfg.vlm, seed=0), SimDynamics(image_size=cfg.env.image_size), planner)
    return EpisodeWalk(agent, task_seed=3, config=0, env_config=dataclasses.replace(cfg.env, max_steps=1))


def test_a_step_is_explained_the_same_each_time_it_is_asked(walk):
    first, again = walk.explain(), walk.explain()
    assert first.action == again.action and len(first.paths) == 2
    table = paths_table(first)
    assert table.index.name == "path" and list(table["Δd"]) == sorted(table["Δd"], reverse=True)


def test_the_walk_takes_the_chosen_action_until_the_episode_ends(walk):
    action = walk.explain().action
    info = walk.step(action)
    assert walk.history == [action] and walk.done and "valid" in info  # max_steps = 1
    with pytest.raises(ValueError, match="the episode is over after 1 steps"):
        walk.explain()
