"""The validity model: which actions the env would refuse at an image, read from the image and the goal.

A refused action leaves the board, and so the camera image, as it was. A diffusion model
conditioned on the action alone cannot know that: whether `insert red` goes in depends on the
pieces under and over red, which only the goal image shows, and an imagined future that draws a
refused insertion succeeding looks to the critic like progress. This model reads the current
image and the goal image (6 channels) and gives one logit per action of the palette
(`ACTIONS`): "the env accepts this action here". `RefusalGate` (`vgmr.models.dynamics`) uses it
to imagine an unchanged image for the actions it calls refused.

One forward pass scores every action, and training supervises every action of the task at
every stored state: its labels come from the rules (`action_validity`), not from rendering.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from transformers import ResNetConfig, ResNetModel

from vgmr.config import ValidityConfig
from vgmr.env import State, Task, parse_action
from vgmr.env.rules import transition
from vgmr.models.common import CheckpointedModule, resolve_device, seeded, to_float_images
from vgmr.models.dynamics import ACTIONS, Dynamics, action_ids, imagine_accepted
from vgmr.models.perception import Perception


def action_validity(task: Task, state: State) -> tuple[np.ndarray, np.ndarray]:
    """(accepted, scored), bool (len(ACTIONS),) each: whether the env accepts each action of the
    palette at `state` (ε = 0), and which of them are actions of this task (the others are never
    proposed, so they are not scored)."""
    accepted = np.zeros(len(ACTIONS), dtype=bool)
    scored = np.zeros(len(ACTIONS), dtype=bool)
    for index, text in enumerate(ACTIONS):
        action = parse_action(text)
        if action.color is not None and action.color not in task.colors:
            continue
        scored[index] = True
        accepted[index] = transition(task, state, action)[1] is None
    return accepted, scored


class ValidityModel(CheckpointedModule):
    """`transformers.ResNetModel` on (current, goal) + a linear head -> one logit per action."""

    config_class = ValidityConfig

    def __init__(self, config: ValidityConfig, seed: int = 0, device: str | torch.device | None = None):
        super().__init__()
        self.config = config
        with seeded(seed):
            self.resnet = ResNetModel(ResNetConfig(
                num_channels=6, embedding_size=config.embedding_size, hidden_sizes=list(config.hidden_sizes),
                depths=list(config.depths), layer_type="basic",
            ))
            self.head = nn.Linear(config.hidden_sizes[-1], len(ACTIONS))
        self.to(resolve_device(device))

    @property
    def device(self) -> torch.device:
        return self.head.weight.device

    def forward(self, images: np.ndarray, goal_images: np.ndarray) -> torch.Tensor:
        """Logits of "accepted" for every action, (B, len(ACTIONS)), from uint8 (B, H, W, 3) images."""
        x = torch.cat([to_float_images(images, self.device), to_float_images(goal_images, self.device)],
                      dim=1)  # (B, 6, H, W)
        return self.head(self.resnet(pixel_values=x).pooler_output.flatten(1))  # (B, A)

    @torch.no_grad()
    def accept_probabilities(self, images: np.ndarray, goal_images: np.ndarray, actions: Sequence[str]) -> np.ndarray:
        """float (B,): the probability that the env accepts each image's action."""
        logits = self(images, goal_images)  # (B, A)
        return torch.sigmoid(logits.gather(1, action_ids(actions, self.device)[:, None]).squeeze(1)).cpu().numpy()

    def accepts(self, images: np.ndarray, goal_images: np.ndarray, actions: Sequence[str]) -> np.ndarray:
        """bool (B,): whether the env accepts each image's action, by `config.threshold`."""
        return self.accept_probabilities(images, goal_images, actions) >= self.config.threshold

    def loss(self, images: np.ndarray, goal_images: np.ndarray, accepted: np.ndarray,
             scored: np.ndarray) -> torch.Tensor:
        """BCE over the scored actions of each row; accepted and scored are bool (B, A)."""
        logits = self(images, goal_images)  # (B, A)
        target = torch.as_tensor(accepted, dtype=torch.float32, device=self.device)  # (B, A)
        mask = torch.as_tensor(scored, dtype=torch.float32, device=self.device)  # (B, A)
        losses = F.binary_cross_entropy_with_logits(logits, target, reduction="none")  # (B, A)
        return (losses * mask).sum() / mask.sum().clamp(min=1)


def gate_verdicts(accepted: np.ndarray, by_order: np.ndarray, threshold: float) -> np.ndarray:
    """bool (B,): the refusal gate's verdicts from the validity model's (`accepted`) and the perception
    head's probabilities (`by_order`, NaN where it has no say), which win at `threshold`."""
    return np.where(np.isnan(by_order), accepted, by_order >= threshold)


class RefusalGate:
    """A learned dynamics model that imagines no change where `validity` says the env refuses the action.

    The env leaves the image as it was after a refused action; the gated model does the same for
    the actions its validity model calls refused, and asks `dynamics` only for the others. It
    needs the goal images (`imagine(..., goal_images=...)`), which show what the validity hinges on.
    With `perception` (`vgmr.models.perception`), that model decides the insertions instead (and,
    with `validity.config.order_pick_ups`, the pick-ups), at `validity.config.insert_threshold`: it
    reads the order the pieces go in, which the validity model does not.
    """

    def __init__(self, dynamics: Dynamics, validity: ValidityModel, perception: Perception | None = None):
        self.dynamics, self.validity, self.perception = dynamics, validity, perception

    def accepts(self, images: np.ndarray, goal_images: np.ndarray, actions: Sequence[str]) -> np.ndarray:
        """bool (B,): whether the gate lets the dynamics imagine each image's action."""
        accepted = self.validity.accepts(images, goal_images, actions)  # (B,)
        if self.perception is not None:
            config = self.validity.config
            by_order = self.perception.accept_probabilities_by_order(images, goal_images, actions,
                                                                    pick_ups=config.order_pick_ups)  # (B,), NaN: no say
            accepted = gate_verdicts(accepted, by_order, config.insert_threshold)
        return accepted

    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None, goal_images: np.ndarray | None = None) -> np.ndarray:
        if goal_images is None:
            raise ValueError("a refusal-gated dynamics model needs the goal images (goal_images=...)")
        accepted = self.accepts(images, goal_images, actions)  # (B,)
        return imagine_accepted(self.dynamics, accepted, images, actions, states, generator, goal_images)
