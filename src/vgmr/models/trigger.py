"""The confidence-based early-exit trigger (paper section 3.4, eqs. 5-6).

A two-layer MLP reads e_i, the VLM's last-layer hidden state at the last output token of
the proposal, and estimates the probability that the proposed action is right (the paper: the
expert's; here, by default, optimal: one step closer to the goal):

    p_i = sigmoid(ReLU(e_i W1 + b1) W2 + b2)                                    (eq. 5)
    L   = -1/N sum_i ( w*alpha3 * y_i log p_i + (1 - y_i) log(1 - p_i) )        (eq. 6)

w*alpha3 is `TriggerConfig.positive_weight`: correct proposals are the majority class, so
their term is reweighted. The planner exits early when p >= `TriggerConfig.threshold`.

What the MLP reads is `TriggerConfig.inputs`: the hidden state e_i (the paper), the proposal's
own confidence (`confidence_features`: its log-probability, its margin over the second candidate
and the entropy of the candidates' distribution), or both side by side. `Trigger.features` builds
that input from what the planner has at hand: the hidden state (when read) and the candidates'
log-probabilities.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from vgmr.config import TriggerConfig
from vgmr.config_checks import TRIGGER_INPUTS
from vgmr.models.common import CheckpointedModule, resolve_device, seeded

INPUTS = TRIGGER_INPUTS
"""what the trigger can read: the VLM's hidden state, the proposal's confidence, or both"""
CONFIDENCE_FEATURES = ("log_prob", "margin", "entropy")
"""the proposal's own confidence, as `confidence_features` computes it"""
LOG_PROB_FLOOR = -30.0
"""log-probabilities are clipped at this floor, which also stands in for a missing second candidate"""


def confidence_features(log_probs: Sequence[float]) -> np.ndarray:
    """(3,) float32: the top candidate's sequence log-probability, its margin over the second's, and
    the entropy (nats) of the candidates' probabilities renormalised over the W candidates, from
    their log-probabilities, best first (`Proposal.log_probs`)."""
    lp = np.maximum(np.asarray(log_probs, dtype=np.float64), LOG_PROB_FLOOR)
    second = lp[1] if len(lp) > 1 else LOG_PROB_FLOOR
    shares = np.exp(lp - lp.max())
    shares /= shares.sum()
    entropy = float(-(shares * np.log(np.maximum(shares, 1e-12))).sum())
    return np.array([lp[0], lp[0] - second, entropy], dtype=np.float32)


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
    """MLP input_size -> hidden_size -> 1 with ReLU; `forward` gives logits, `predict` p, both of the
    inputs `features` builds."""

    config_class = TriggerConfig

    def __init__(self, config: TriggerConfig, seed: int = 0, device: str | torch.device | None = None):
        super().__init__()
        self.config = config
        with seeded(seed):
            self.net = nn.Sequential(
                nn.Linear(self.input_size, config.hidden_size), nn.ReLU(), nn.Linear(config.hidden_size, 1),
            )
        self.to(resolve_device(device))

    @property
    def device(self) -> torch.device:
        return self.net[0].weight.device

    @property
    def reads_hidden(self) -> bool:
        """Whether the trigger reads the VLM's hidden state (else the planner need not compute it)."""
        return "hidden" in self.config.inputs.split("+")

    @property
    def input_size(self) -> int:
        parts = self.config.inputs.split("+")
        return self.config.in_features * ("hidden" in parts) + len(CONFIDENCE_FEATURES) * ("confidence" in parts)

    def features(self, hidden: torch.Tensor | None, log_probs: Sequence[Sequence[float]]) -> torch.Tensor:
        """The MLP's input (B, input_size) for B proposals: their hidden states (B, in_features), None
        when the trigger does not read them, and each one's candidate log-probabilities, best first."""
        parts = []
        if self.reads_hidden:
            if hidden is None:
                raise ValueError(f"trigger.inputs={self.config.inputs!r} reads the hidden state; none was given")
            parts.append(hidden.to(self.device, torch.float32))  # (B, in_features)
        if "confidence" in self.config.inputs.split("+"):
            confidence = np.stack([confidence_features(lp) for lp in log_probs])  # (B, 3)
            parts.append(torch.as_tensor(confidence, device=self.device))
        return torch.cat(parts, dim=-1)  # (B, input_size)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """Logits of "the proposal is right" for inputs (B, input_size), (B,)."""
        return self.net(features.to(self.device, torch.float32)).squeeze(-1)  # (B,)

    @torch.no_grad()
    def predict(self, features: torch.Tensor) -> torch.Tensor:
        """p of eq. 5 for inputs (B, input_size), (B,)."""
        return torch.sigmoid(self(features))

    def loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Eq. 6 with w*alpha3 = `config.positive_weight`; labels are 1 where the proposal is right."""
        return weighted_bce(logits, labels.to(logits.device), self.config.positive_weight)
