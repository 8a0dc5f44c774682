"""The critic: a ResNet-34-layout network that estimates the advantage Δd of a plan.

Input: the current image I_t, the imagined future I_{t+H} and the goal I_g, stacked on the
channels (9 channels); output: Δd = d(s_t) - d(s_{t+H}) as a scalar, fitted with MSE
(paper section 4.1: ResNet-34 backbone, MSE loss).
"""

from __future__ import annotations


import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from transformers import ResNetConfig, ResNetModel

from vgmr.config import CriticConfig
from vgmr.models.common import CheckpointedModule, resolve_device, seeded, to_float_images

Images = np.ndarray | list[np.ndarray]


class Critic(CheckpointedModule):
    """`transformers.ResNetModel` (basic blocks, `config.depths`) + a linear head -> Δd."""

    config_class = CriticConfig

    def __init__(self, config: CriticConfig, seed: int = 0, device: str | torch.device | None = None):
        super().__init__()
        self.config = config
        with seeded(seed):
            self.resnet = ResNetModel(ResNetConfig(
                num_channels=9, embedding_size=config.embedding_size, hidden_sizes=list(config.hidden_sizes),
                depths=list(config.depths), layer_type="basic",
            ))
            self.head = nn.Linear(config.hidden_sizes[-1], 1)
        self.to(resolve_device(device))

    @property
    def device(self) -> torch.device:
        return self.head.weight.device

    def forward(self, images: Images, future_images: Images, goal_images: Images) -> torch.Tensor:
        """Estimated Δd for each (current, future, goal) triple of uint8 (B, H, W, 3) images, (B,)."""
        x = torch.cat([to_float_images(batch, self.device) for batch in (images, future_images, goal_images)],
                      dim=1)  # (B, 9, H, W)
        pooled = self.resnet(pixel_values=x).pooler_output  # (B, C, 1, 1)
        return self.head(pooled.flatten(1)).squeeze(-1)  # (B,)

    def loss(self, images: Images, future_images: Images, goal_images: Images,
             delta_d: torch.Tensor | np.ndarray | list[float]) -> torch.Tensor:
        """Mean squared error between the estimated and the true Δd."""
        prediction = self(images, future_images, goal_images)  # (B,)
        target = torch.as_tensor(np.asarray(delta_d, dtype=np.float32), device=self.device)  # (B,)
        return F.mse_loss(prediction, target)
