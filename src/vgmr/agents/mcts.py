"""MCTS baseline: VLM prior for expansion, UCT/PUCT selection, value from the simulator's expert distance.

Every node is a true simulator state (the baseline plans with the simulator, as
in the paper, whose MCTS takes its value from the expert policy); expanding a
node renders it and asks the VLM for its top-k actions, whose probabilities are
the priors. The value of a node is the share of the root's distance to the goal
it has covered, (d(root) - d(s)) / d(root). After the simulation budget the most
visited root action is executed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vgmr.agents.timing import timed
from vgmr.env import AssemblyEnv, Expert, State, Task
from vgmr.env.rules import is_success, next_state
from vgmr.models import Context, VLMPolicy


@dataclass
class Node:
    state: State
    history: list[str]
    prior: float = 1.0
    visits: int = 0
    value_sum: float = 0.0
    children: dict[str, "Node"] = field(default_factory=dict)

    @property
    def value(self) -> float:
        return self.value_sum / self.visits if self.visits else 0.0


class MCTSAgent:
    def __init__(self, policy: VLMPolicy, simulations: int, exploration: float, top_k: int):
        self.policy, self.simulations, self.exploration, self.top_k = policy, simulations, exploration, top_k
        self._renderer: AssemblyEnv | None = None

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        seconds: dict[str, float] = {}
        task, expert = obs["task"], Expert(obs["task"])
        root = Node(obs["state"], list(history))
        d_root = max(expert.distance(root.state), 1)
        with timed(seconds, "search"):
            self._expand(root, task, obs, obs["image"])
            proposed = max(root.children, key=lambda a: root.children[a].prior)
            for _ in range(self.simulations):
                path = [root]
                while path[-1].children and not is_success(path[-1].state):
                    path.append(self._select(path[-1]))
                leaf = path[-1]
                if not is_success(leaf.state) and leaf.visits > 0:
                    self._expand(leaf, task, obs)
                value = (d_root - expert.distance(leaf.state)) / d_root
                for node in path:
                    node.visits += 1
                    node.value_sum += value
        action = max(root.children, key=lambda a: (root.children[a].visits, root.children[a].prior))
        return action, {"proposed": proposed, "final": action, "reflected": False, "seconds": seconds,
                        "visits": {a: child.visits for a, child in root.children.items()}}

    def _select(self, node: Node) -> Node:
        """Every child once (by prior), then PUCT: the child maximising Q + c P sqrt(N) / (1 + n)."""
        unvisited = [c for c in node.children.values() if c.visits == 0]
        if unvisited:  # an untried action has no Q yet; a confident prior must not starve it
            return max(unvisited, key=lambda c: c.prior)
        scale = self.exploration * math.sqrt(node.visits)
        return max(node.children.values(), key=lambda c: c.value + scale * c.prior / (1 + c.visits))

    def _expand(self, node: Node, task: Task, obs: dict[str, Any], image: np.ndarray | None = None) -> None:
        if image is None:
            image = self._render(task, node.state)
        context = Context(obs["goal_image"], image, node.history, list(obs["colors"]))
        proposal = self.policy.propose([context], width=self.top_k)[0]
        priors = np.exp(np.array(proposal.log_probs) - max(proposal.log_probs))
        priors /= priors.sum()
        for action, prior in zip(proposal.actions, priors):
            node.children[action] = Node(next_state(task, node.state, action), [*node.history, action], float(prior))

    def _render(self, task: Task, state: State) -> np.ndarray:
        if self._renderer is None or self._renderer.task != task:
            if self._renderer is not None:
                self._renderer.close()
            self._renderer = AssemblyEnv(task, image_size=self.policy.config.image_size)
        return self._renderer.render_state(state)
