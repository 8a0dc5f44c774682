"""ReflectVLM (Feng et al. 2025), the baseline: one greedy imagined future, judged from its image.

Propose the top action, imagine the greedy H-step continuation with the dynamics
(the VLM proposing at each imagined image), append the final imagined image I_{t+H}
and the plan to the reflect prompt, and decode the revised action. It reflects at
every step (no trigger) and uses its own post-trained policy: the value of the
future is left implicit in the picture.
"""

from __future__ import annotations

from typing import Any

from vgmr.agents.timing import timed
from vgmr.models import Context, VLMPolicy
from vgmr.models.dynamics import Dynamics, SimDynamics
from vgmr.planner.search import imagine_paths


class ReflectVLMAgent:
    def __init__(self, policy: VLMPolicy, dynamics: Dynamics, horizon: int):
        self.policy, self.dynamics, self.horizon = policy, dynamics, horizon
        self.needs_state = isinstance(dynamics, SimDynamics)

    def act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        seconds: dict[str, float] = {}
        context = Context(obs["goal_image"], obs["image"], list(history), list(obs["colors"]))
        with timed(seconds, "propose"):
            proposal = self.policy.propose([context], width=1)[0]
        task, state = (obs["task"], obs["state"]) if self.needs_state else (None, None)
        if self.needs_state:
            self.dynamics.bind(task)
        with timed(seconds, "imagine"):
            (path,) = imagine_paths(self.policy, self.dynamics, context, proposal, 1, 1, self.horizon, task, state)
        reflect = Context(context.goal_image, context.image, context.history, context.colors,
                          plan=path.actions, future_image=path.images[-1])
        with timed(seconds, "decode"):
            action = self.policy.propose([reflect], width=1)[0].actions[0]
        return action, {"proposed": proposal.actions[0], "final": action, "reflected": True,
                        "plans": [path.actions], "seconds": seconds}
