"""The validity model: which actions the env would refuse at an image, read from the image and the goal.

A refused action leaves the board, and so the camera image, as it was. A diffusion model
conditioned on the action alone cannot know that: whether `insert red` goes in depends on the
pieces under and over red, which only the goal image shows, and an imagined future that draws a
refused insertion succeeding looks to the critic like progress. This model reads the current
image and the goal image and says "the env accepts this action here". `RefusalGate` uses it
to imagine an unchanged image for the actions it calls refused.

Two ways to tell it the action (`ValidityConfig.conditioning`). "palette": the two images in
(6 channels), one logit per action of `ACTIONS` out, so one pass scores every action and training
supervises every action of the task at every stored state; the pooled features must then carry,
for every colour at once, whether its piece can go in. "action": the judged action comes in as
input planes (`action_planes`: where each image shows its colour, and its verb), and one logit
comes out, so that the same colour-blind rule (is the marked piece under or over the pieces it
crosses, and are they in) serves every colour. Labels come from the rules (`action_validity`).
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
from vgmr.env.actions import DONE, VERBS
from vgmr.env.rules import transition
from vgmr.env.scene import RGB
from vgmr.models.common import CheckpointedModule, resolve_device, seeded, to_float_images
from vgmr.models.dynamics import ACTIONS, Dynamics, action_ids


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


VERB_PLANES = (*VERBS, DONE)
"""the verbs an action of the "action" conditioning can have, one constant input plane each"""
COLOUR_WIDTH = 0.15
"""RGB distance (channels in [0, 1]) at which a pixel's match with the action's colour falls to exp(-1/2): the
rendered colours are shaded, and the palette's nearest pair (orange, red) lies 0.47 apart"""
PAIRS_PER_ROW = 3
"""actions scored per stored state when the model reads one action at a time, insertions three times as likely as
the others: only they can be refused for the order the pieces go in, which is what the model must learn"""


def action_planes(images: np.ndarray, goal_images: np.ndarray, actions: Sequence[str],
                  device: torch.device) -> torch.Tensor:
    """(B, 2 + len(VERB_PLANES), H, W): where the current and the goal image show each action's colour (a soft match
    with its rendered RGB), then its verb one-hot; zeros where an action has no colour."""
    parsed = [parse_action(action) for action in actions]
    rgb = torch.tensor([RGB[a.color] if a.color else (-9.0, -9.0, -9.0) for a in parsed], device=device)  # (B, 3)
    matches = []
    for batch in (images, goal_images):
        pixels = (to_float_images(batch, device) + 1) / 2  # (B, 3, H, W) in [0, 1]
        distance = (pixels - rgb[:, :, None, None]).square().sum(1, keepdim=True)  # (B, 1, H, W)
        matches.append(torch.exp(-distance / (2 * COLOUR_WIDTH ** 2)))
    verbs = torch.zeros(len(parsed), len(VERB_PLANES), *matches[0].shape[2:], device=device)  # (B, V, H, W)
    verbs[torch.arange(len(parsed)), [VERB_PLANES.index(a.verb) for a in parsed]] = 1.0
    return torch.cat([*matches, verbs], dim=1)


class ValidityModel(CheckpointedModule):
    """`transformers.ResNetModel` on (current, goal) + a linear head -> whether the env accepts an action.

    `config.conditioning` "palette": one logit per action of `ACTIONS`, every action judged in one pass;
    "action": the judged action's `action_planes` join the input, and one logit comes out."""

    config_class = ValidityConfig

    def __init__(self, config: ValidityConfig, seed: int = 0, device: str | torch.device | None = None):
        super().__init__()
        self.config = config
        reads_action = config.conditioning == "action"
        with seeded(seed):
            self.resnet = ResNetModel(ResNetConfig(
                num_channels=6 + (2 + len(VERB_PLANES) if reads_action else 0),
                embedding_size=config.embedding_size, hidden_sizes=list(config.hidden_sizes),
                depths=list(config.depths), layer_type="basic",
            ))
            self.head = nn.Linear(config.hidden_sizes[-1], 1 if reads_action else len(ACTIONS))
        self.to(resolve_device(device))

    @property
    def device(self) -> torch.device:
        return self.head.weight.device

    def head_logits(self, images: np.ndarray, goal_images: np.ndarray,
                    actions: Sequence[str] | None = None) -> torch.Tensor:
        """The head's logits, (B, len(ACTIONS)) with the "palette" conditioning (`actions` unread), else (B, 1)."""
        x = torch.cat([to_float_images(images, self.device), to_float_images(goal_images, self.device)],
                      dim=1)  # (B, 6, H, W)
        if self.config.conditioning == "action":
            x = torch.cat([x, action_planes(images, goal_images, actions, self.device)], dim=1)  # (B, 6 + 2 + V, H, W)
        return self.head(self.resnet(pixel_values=x).pooler_output.flatten(1))

    def forward(self, images: np.ndarray, goal_images: np.ndarray, actions: Sequence[str]) -> torch.Tensor:
        """Logits of "accepted" of each image's action, (B,), from uint8 (B, H, W, 3) images."""
        logits = self.head_logits(images, goal_images, actions)  # (B, A) or (B, 1)
        if self.config.conditioning == "action":
            return logits[:, 0]
        return logits.gather(1, action_ids(actions, self.device)[:, None]).squeeze(1)

    @torch.no_grad()
    def accept_probabilities(self, images: np.ndarray, goal_images: np.ndarray, actions: Sequence[str]) -> np.ndarray:
        """float (B,): the probability that the env accepts each image's action."""
        return torch.sigmoid(self(images, goal_images, actions)).cpu().numpy()

    def accepts(self, images: np.ndarray, goal_images: np.ndarray, actions: Sequence[str]) -> np.ndarray:
        """bool (B,): whether the env accepts each image's action, by `config.threshold`."""
        return self.accept_probabilities(images, goal_images, actions) >= self.config.threshold

    def loss(self, images: np.ndarray, goal_images: np.ndarray, accepted: np.ndarray,
             scored: np.ndarray) -> torch.Tensor:
        """BCE over the scored actions of each row (bool (B, A) each, over `ACTIONS`): all of them with the
        "palette" conditioning, `PAIRS_PER_ROW` of them drawn with "action"."""
        target = torch.as_tensor(accepted, dtype=torch.float32, device=self.device)  # (B, A)
        mask = torch.as_tensor(scored, dtype=torch.float32, device=self.device)  # (B, A)
        if self.config.conditioning == "action":
            weights = mask * torch.tensor([3.0 if a.startswith("insert") else 1.0 for a in ACTIONS],
                                          device=self.device)  # (B, A)
            picked = torch.multinomial(weights, PAIRS_PER_ROW, replacement=True)  # (B, P)
            rows = np.repeat(np.arange(len(images)), PAIRS_PER_ROW)  # (B * P,)
            logits = self(images[rows], goal_images[rows], [ACTIONS[i] for i in picked.flatten().tolist()])
            return F.binary_cross_entropy_with_logits(logits, target.gather(1, picked).flatten())
        logits = self.head_logits(images, goal_images)  # (B, A)
        losses = F.binary_cross_entropy_with_logits(logits, target, reduction="none")  # (B, A)
        return (losses * mask).sum() / mask.sum().clamp(min=1)


class RefusalGate:
    """A learned dynamics model that imagines no change where `validity` says the env refuses the action.

    The env leaves the image as it was after a refused action; the gated model does the same for
    the actions its validity model calls refused, and asks `dynamics` only for the others. It
    needs the goal images (`imagine(..., goal_images=...)`), which show what the validity hinges on.
    """

    def __init__(self, dynamics: Dynamics, validity: ValidityModel):
        self.dynamics, self.validity = dynamics, validity

    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None, goal_images: np.ndarray | None = None) -> np.ndarray:
        if goal_images is None:
            raise ValueError("a refusal-gated dynamics model needs the goal images (goal_images=...)")
        accepted = self.validity.accepts(images, goal_images, actions)  # (B,)
        out = images.copy()  # (B, H, W, 3): a refused action changes nothing
        if accepted.any():
            keep = np.flatnonzero(accepted)
            out[keep] = self.dynamics.imagine(images[keep], [actions[i] for i in keep],
                                              None if states is None else [states[i] for i in keep],
                                              generator=generator, goal_images=goal_images[keep])
        return out
