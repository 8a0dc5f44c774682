"""One episode walked by hand, each step explained by the planner (`notebooks/explore_planner`).

`EpisodeWalk` holds the environment, the history and the agent of one episode. `explain()`
asks the value-guided agent what it imagines at the current step (`ValueGuidedAgent.explain`:
the K paths, their Δd, the first answer token's distributions); `step(action)` takes an
action, as the evaluation's episode loop would, so that a notebook cell run again and again
walks the episode forward and shows the imagined futures of every step.
"""

from __future__ import annotations

from typing import Any

import pandas as pd

from vgmr.agents.value_guided import StepExplanation, ValueGuidedAgent
from vgmr.config import EnvConfig
from vgmr.env import AssemblyEnv, generate_task
from vgmr.models.common import seeded


class EpisodeWalk:
    """The episode of task `task_seed` in initial configuration `config`, reset as the evaluation
    resets it, played by `agent` one explained step at a time."""

    def __init__(self, agent: ValueGuidedAgent, task_seed: int, config: int, env_config: EnvConfig):
        self.agent = agent
        self.task = generate_task(task_seed, level=env_config.level, config=config)
        self.env = AssemblyEnv(self.task, config=env_config)
        self.reset_seed = task_seed * 10 + config  # the evaluation's reset seed of this episode (`harness.evaluate`)
        self.obs, _ = self.env.reset(seed=self.reset_seed)
        self.history: list[str] = []
        self.done = False

    def agent_obs(self) -> dict[str, Any]:
        """The observation the agent reads: the images, the colours, and the simulator's truth
        (for simulator dynamics and the oracle value only)."""
        return {**self.obs, "colors": list(self.task.colors), "task": self.task, "state": self.env.get_state()}

    def explain(self) -> StepExplanation:
        """What the planner imagines and decides at the current step; the same each time it is
        asked at this step (the dynamics' noise is seeded by the episode and the step)."""
        if self.done:
            raise ValueError(f"the episode is over after {len(self.history)} steps; start another walk")
        with seeded(self.reset_seed * 1000 + len(self.history)):
            return self.agent.explain(self.agent_obs(), list(self.history))

    def step(self, action: str) -> dict[str, Any]:
        """Take `action`; the environment's step info (`valid`: whether the env accepted it)."""
        if self.done:
            raise ValueError(f"the episode is over after {len(self.history)} steps; start another walk")
        # as `act` does after deciding, so that the agent's episode memory learns what this action did
        self.agent.observed.chose(self.obs["image"], action)
        self.obs, _, terminated, truncated, info = self.env.step(action)
        self.history.append(action)
        self.done = terminated or truncated
        return info

    def distance(self) -> int:
        """The expert's distance from the current state to the goal, in steps."""
        return self.env.expert.distance(self.env.get_state())

    def solved(self) -> bool:
        return bool(self.env.is_success())


def paths_table(explanation: StepExplanation) -> pd.DataFrame:
    """One row per imagined path: its actions and its Δd, the highest Δd first."""
    table = pd.DataFrame({"actions": [" -> ".join(path.actions) for path in explanation.paths],
                          "Δd": [float(a) for a in explanation.advantages]}).rename_axis("path")
    return table.sort_values("Δd", ascending=False, kind="stable")
