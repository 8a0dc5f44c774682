"""The confidence-based early-exit trigger (paper section 3.4, eqs. 5-6).

A two-layer MLP reads e_i, the VLM's last-layer hidden state at the last output token of
the proposal, and estimates the probability that the proposed action is the expert's:

    p_i = sigmoid(ReLU(e_i W1 + b1) W2 + b2)                                    (eq. 5)
    L   = -1/N sum_i ( w*alpha3 * y_i log p_i + (1 - y_i) log(1 - p_i) )        (eq. 6)

w*alpha3 is `TriggerConfig.positive_weight`: correct proposals are the majority class, so
their term is reweighted. The planner exits early when p >= `TriggerConfig.threshold`.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from vgmr.config import TriggerConfig
from vgmr.models.common import CheckpointedModule, resolve_device, seeded


def weighted_bce(logits: torch.Tensor, labels: torch.Tensor, positive_weight: float) -> torch.Tensor:
    """Eq. 6 on logits z (p = sigmoid(z)); log-sigmoids keep it finite for saturated p."""
    labels = labels.to(logits.dtype)
    log_p, log_not_p = F.logsigmoid(logits), F.logsigmoid(-logits)  # log p, log(1 - p)
    return -(positive_weight * labels * log_p + (1 - labels) * log_not_p).mean()


def balanced_positive_weight(labels: np.ndarray | list[int]) -> float:
    """A w that balances the classes, n_negative / n_positive (1 when a class is absent)."""
    labels = np.asarray(labels)
    positives, negatives = int((labels == 1).sum()), int((labels == 0).sum())
    return negatives / positives if positives and negatives else 1.0


class Trigger(CheckpointedModule):
    """MLP in_features -> hidden_size -> 1 with ReLU; `forward` gives logits, `predict` p."""

    config_class = TriggerConfig

    def __init__(self, config: TriggerConfig, seed: int = 0, device: str | torch.device | None = None):
        super().__init__()
        self.config = config
        with seeded(seed):
            self.net = nn.Sequential(
                nn.Linear(config.in_features, config.hidden_size), nn.ReLU(), nn.Linear(config.hidden_size, 1),
            )
        self.to(resolve_device(device))

    @property
    def device(self) -> torch.device:
        return self.net[0].weight.device

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        """Logits of "the proposal is right" for hidden states (B, in_features), (B,)."""
        return self.net(hidden.to(self.device, torch.float32)).squeeze(-1)  # (B,)

    @torch.no_grad()
    def predict(self, hidden: torch.Tensor) -> torch.Tensor:
        """p of eq. 5 for hidden states (B, in_features), (B,)."""
        return torch.sigmoid(self(hidden))

    def loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Eq. 6 with w*alpha3 = `config.positive_weight`; labels are 1 where proposal = expert."""
        return weighted_bce(logits, labels.to(logits.device), self.config.positive_weight)
