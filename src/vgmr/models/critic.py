"""The critic: a ResNet-34-layout network that estimates the advantage Δd of a plan.

Input: the current image I_t, the imagined future I_{t+H} and the goal I_g, stacked on the
channels (9 channels), and (unless `plan_embedding_size` is 0) the plan a_{t:t+H-1} itself;
output: Δd = d(s_t) - d(s_{t+H}) as a scalar, fitted with MSE (paper section 4.1: ResNet-34
backbone, MSE loss).

Why the plan: an imagined future is a blurred guess, and a critic that reads only images
ranks the K paths by the dynamics model's noise. The actions are exact; with them the
critic can judge what the plan did from the current image, and use the future image
where it is clear.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from transformers import ResNetConfig, ResNetModel

from vgmr.config import CriticConfig
from vgmr.models.common import CheckpointedModule, resolve_device, seeded, to_float_images
from vgmr.models.dynamics import ACTIONS

Images = np.ndarray | list[np.ndarray]

# One embedding per action over the full palette (the dynamics model's action ids); a plan's
# steps are summed with a position embedding each, so plans cut at the episode's end need no padding.
PLAN_ACTIONS: tuple[str, ...] = ACTIONS
MAX_PLAN_STEPS = 8


class Critic(CheckpointedModule):
    """`transformers.ResNetModel` (basic blocks, `config.depths`) + a head -> Δd."""

    config_class = CriticConfig

    def __init__(self, config: CriticConfig, seed: int = 0, device: str | torch.device | None = None):
        super().__init__()
        self.config = config
        width, plan_width = config.hidden_sizes[-1], config.plan_embedding_size
        with seeded(seed):
            self.resnet = ResNetModel(ResNetConfig(
                num_channels=9, embedding_size=config.embedding_size, hidden_sizes=list(config.hidden_sizes),
                depths=list(config.depths), layer_type="basic",
            ))
            if plan_width:
                self.action_embedding = nn.Embedding(len(PLAN_ACTIONS), plan_width)
                self.step_embedding = nn.Embedding(MAX_PLAN_STEPS, plan_width)
                # whether an action helps depends on the board: the head mixes the two
                self.head = nn.Sequential(nn.Linear(width + plan_width, width), nn.ReLU(), nn.Linear(width, 1))
            else:
                self.head = nn.Sequential(nn.Linear(width, 1))
        self._action_ids = {action: i for i, action in enumerate(PLAN_ACTIONS)}
        self.to(resolve_device(device))

    @property
    def device(self) -> torch.device:
        return self.head[-1].weight.device

    @property
    def reads_plan(self) -> bool:
        return self.config.plan_embedding_size > 0

    def forward(self, images: Images, future_images: Images, goal_images: Images,
                plans: Sequence[Sequence[str]] | None = None) -> torch.Tensor:
        """Estimated Δd for each (current, future, goal[, plan]) of uint8 (B, H, W, 3) images, (B,).

        A critic that does not read futures (`config.reads_future` False) reads the current image in their place.

        `plans` (B lists of action texts) is required when the critic reads plans."""
        if not self.config.reads_future:  # the input keeps 9 channels, so a critic that reads futures fine-tunes
            future_images = images
        x = torch.cat([to_float_images(batch, self.device) for batch in (images, future_images, goal_images)],
                      dim=1)  # (B, 9, H, W)
        features = self.resnet(pixel_values=x).pooler_output.flatten(1)  # (B, C)
        if self.reads_plan:
            if plans is None or len(plans) != features.shape[0]:
                raise ValueError(f"this critic reads plans: pass one plan per image ({features.shape[0]}), got "
                                 f"{None if plans is None else len(plans)}")
            features = torch.cat([features, self.embed_plans(plans)], dim=1)  # (B, C + E)
        return self.head(features).squeeze(-1)  # (B,)

    def embed_plans(self, plans: Sequence[Sequence[str]]) -> torch.Tensor:
        """(B, E): the sum over each plan's steps of its action's and its position's embedding."""
        out = []
        for plan in plans:
            if not 1 <= len(plan) <= MAX_PLAN_STEPS:
                raise ValueError(f"plan {list(plan)!r}; allowed: 1 to {MAX_PLAN_STEPS} actions")
            unknown = [a for a in plan if a not in self._action_ids]
            if unknown:
                raise ValueError(f"plan actions {unknown!r} are not actions over the palette; allowed: {PLAN_ACTIONS}")
            ids = torch.tensor([self._action_ids[a] for a in plan], device=self.device)  # (T,)
            steps = torch.arange(len(plan), device=self.device)  # (T,)
            out.append((self.action_embedding(ids) + self.step_embedding(steps)).sum(dim=0))  # (E,)
        return torch.stack(out)  # (B, E)

    def loss(self, images: Images, future_images: Images, goal_images: Images,
             delta_d: torch.Tensor | np.ndarray | list[float],
             plans: Sequence[Sequence[str]] | None = None) -> torch.Tensor:
        """Mean squared error between the estimated and the true Δd."""
        prediction = self(images, future_images, goal_images, plans)  # (B,)
        target = torch.as_tensor(np.asarray(delta_d, dtype=np.float32), device=self.device)  # (B,)
        return F.mse_loss(prediction, target)
