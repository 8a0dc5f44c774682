"""ReflectVLM (Feng et al. 2025), the baseline: one greedy imagined future, judged from its image.

Propose the top action, imagine the greedy H-step continuation with the dynamics
(the VLM proposing at each imagined image), append the final imagined image I_{t+H}
and the plan to the reflect prompt, and decode the revised action. It reflects at
every step (no trigger) and uses its own post-trained policy: the value of the
future is left implicit in the picture.

With the episode memory (`RemembersEpisode`) it reads it as ours does: the plan starts with
the best action this image has not refused (`avoid_refused`; a refused answer gives way to it),
and the imagined future replays the transitions the episode has shown (`replay_observed`).
"""

from __future__ import annotations

from typing import Any

from vgmr.agents.base import RemembersEpisode
from vgmr.agents.timing import timed
from vgmr.models import Context, VLMPolicy
from vgmr.models.dynamics import Dynamics, SimDynamics
from vgmr.planner.observed import ObservedTransitions, Replaying
from vgmr.planner.search import imagine_paths


class ReflectVLMAgent(RemembersEpisode):
    def __init__(self, policy: VLMPolicy, dynamics: Dynamics, horizon: int, avoid_refused: bool = False,
                 replay_observed: bool = False, width: int = 1):
        self.policy, self.dynamics, self.horizon = policy, dynamics, horizon
        self.avoid_refused, self.replay_observed, self.width = avoid_refused, replay_observed, width
        self.needs_state = isinstance(dynamics, SimDynamics)
        self.observed = ObservedTransitions()

    def _act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        seconds: dict[str, float] = {}
        context = Context(obs["goal_image"], obs["image"], list(history), list(obs["colors"]))
        with timed(seconds, "propose"):
            proposal, kept, refused = self._propose_unrefused(self.policy, context, self.avoid_refused, self.width)
        task, state = (obs["task"], obs["state"]) if self.needs_state else (None, None)
        if self.needs_state:
            self.dynamics.bind(task)
        dynamics = Replaying(self.dynamics, self.observed) if self.replay_observed else self.dynamics
        with timed(seconds, "imagine"):
            (path,) = imagine_paths(self.policy, dynamics, context, kept, 1, 1, self.horizon, task, state)
        reflect = Context(context.goal_image, context.image, context.history, context.colors,
                          plan=path.actions, future_image=path.images[-1])
        with timed(seconds, "decode"):
            decoded = self.policy.propose([reflect], width=1)[0].actions[0]
        action = path.actions[0] if decoded in refused else decoded
        info = {"proposed": proposal.actions[0], "final": action, "reflected": True,
                "plans": [path.actions], "seconds": seconds}
        if action != decoded:
            info["avoided"] = decoded
        return action, info
