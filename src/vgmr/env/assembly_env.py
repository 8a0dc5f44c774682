"""`AssemblyEnv`: the board-assembly task as a gymnasium environment with text actions."""

from __future__ import annotations

import string

import gymnasium as gym
import numpy as np

from vgmr.config import EnvConfig
from vgmr.env.actions import ActionParseError, parse_action
from vgmr.env.expert import Expert
from vgmr.env.rules import State, check_state, failed, is_success, transition
from vgmr.env.scene import Scene
from vgmr.env.task import Task


class AssemblyEnv(gym.Env):
    """Assemble `task`'s board from images; actions are text such as "pick up red".

    Observations: {"image", "goal_image"}, uint8 (H, W, 3): the image shows the
    whole scene (board, table, hand), the goal image the assembled board close
    up. Reward 1 on the step
    that completes the board, which also terminates; `max_steps` truncates.
    `reset(seed)` seeds only the failure draws: the task fixes the start.

    `info` after a step: "valid" (the action parsed and its preconditions held),
    "error" (why not, else None), "failed" (valid but failed, probability
    `failure_rate`), "success", and "distance" (the expert's d(s, s_g)).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        task: Task,
        image_size: int | None = None,
        failure_rate: float | None = None,
        max_steps: int | None = None,
        config: EnvConfig | None = None,
        render_mode: str | None = "rgb_array",
    ):
        config = config or EnvConfig()
        self.task = task
        self.image_size = image_size if image_size is not None else config.image_size
        self.failure_rate = failure_rate if failure_rate is not None else config.failure_rate
        self.max_steps = max_steps if max_steps is not None else config.max_steps
        if not 0.0 <= self.failure_rate < 1.0:
            raise ValueError(f"failure_rate={self.failure_rate}; allowed: 0 <= failure_rate < 1")
        if not 16 <= self.image_size <= 128:
            raise ValueError(f"image_size={self.image_size}; allowed: 16 to 128 pixels")
        self.render_mode = render_mode
        image = gym.spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        self.observation_space = gym.spaces.Dict({"image": image, "goal_image": image})
        self.action_space = gym.spaces.Text(max_length=24, charset=string.ascii_lowercase + " ")
        self.expert = Expert(task)
        self._scene = Scene(task, self.image_size)
        self._goal_state = State(tuple((c, "inserted") for c in task.colors))
        self._goal_image = self._scene.render(self._goal_state, camera="board")
        self._state = State.initial(task)
        self._image = self._scene.render(self._state)
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Back to the task's initial state (or `options["state"]`, a State or its dict)."""
        super().reset(seed=seed)
        start = (options or {}).get("state")
        self.set_state(start if start is not None else State.initial(self.task))
        self._steps = 0
        return self._observation(), self._info(valid=True, error=None, failed=False)

    def step(self, action: str):
        self._steps += 1
        try:
            parsed = parse_action(action, self.task.colors)
            next_state, error = transition(self.task, self._state, parsed)
        except ActionParseError as parse_error:
            parsed, next_state, error = None, self._state, str(parse_error)
        valid = error is None
        did_fail = valid and self.failure_rate > 0 and self.np_random.random() < self.failure_rate
        if did_fail:
            next_state = failed(self._state, parsed)
        if next_state != self._state:
            self._state = next_state
            self._image = self._scene.render(next_state)
        success = is_success(self._state)
        truncated = not success and self._steps >= self.max_steps
        info = self._info(valid=valid, error=error, failed=did_fail)
        return self._observation(), float(success), success, truncated, info

    def get_state(self) -> State:
        return self._state

    def set_state(self, state: State | dict) -> None:
        state = State.from_dict(state) if isinstance(state, dict) else state
        check_state(self.task, state)
        self._state = state
        self._image = self._scene.render(state)

    def render_state(self, state: State) -> np.ndarray:
        """The image of any state of this task, without changing the env."""
        return self._scene.render(state)

    def is_success(self) -> bool:
        return is_success(self._state)

    def render(self) -> np.ndarray:
        return self._image.copy()

    def close(self) -> None:
        self._scene.close()

    def _observation(self) -> dict[str, np.ndarray]:
        return {"image": self._image.copy(), "goal_image": self._goal_image.copy()}

    def _info(self, valid: bool, error: str | None, failed: bool) -> dict:
        return {
            "valid": valid, "error": error, "failed": failed,
            "success": is_success(self._state), "distance": self.expert.distance(self._state),
            "steps": self._steps,
        }
