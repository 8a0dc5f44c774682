"""Training the critic (MSE on Δd), the trigger (eq. 6) and the diffusion dynamics (DDPM loss).

Each has an objective module (forward(batch) -> loss, so `fit` can run it through
accelerate) and a function that builds its examples from the stored datasets.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset, TensorDataset

from vgmr.config import TrainConfig
from vgmr.data import ImageDataset
from vgmr.models import Context, Critic, Trigger, VLMPolicy
from vgmr.models.dynamics import DiffusionDynamics
from vgmr.training.loop import FitResult, fit
from vgmr.training.policy import task_colors

CRITIC_COLUMNS = ("image", "future_image", "goal_image", "delta_d")
DYNAMICS_COLUMNS = ("image", "action", "next_image")


def stack_rows(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Collate dicts of numpy images / scalars / strings into batched arrays and lists."""
    out = {}
    for key in rows[0]:
        values = [row[key] for row in rows]
        out[key] = np.stack(values) if isinstance(values[0], np.ndarray) else values
    return out


def image_rows(sources: Sequence[str | Path], kind: str, columns: Sequence[str]) -> Dataset:
    return ConcatDataset([ImageDataset(source, kind, columns=list(columns)) for source in sources])


class CriticObjective(torch.nn.Module):
    def __init__(self, critic: Critic):
        super().__init__()
        self.critic = critic

    def forward(self, batch: dict[str, Any]) -> torch.Tensor:
        return self.critic.loss(batch["image"], batch["future_image"], batch["goal_image"], batch["delta_d"])


class TriggerObjective(torch.nn.Module):
    def __init__(self, trigger: Trigger):
        super().__init__()
        self.trigger = trigger

    def forward(self, batch: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        hidden, labels = batch
        return self.trigger.loss(self.trigger(hidden), labels)


class DynamicsObjective(torch.nn.Module):
    def __init__(self, dynamics: DiffusionDynamics, seed: int):
        super().__init__()
        self.unet = dynamics.unet
        self._dynamics = dynamics  # not a Module: kept out of the parameter tree
        self._noise = torch.Generator().manual_seed(seed)  # seeded noise and timesteps

    def forward(self, batch: dict[str, Any]) -> torch.Tensor:
        return self._dynamics.loss(batch["image"], batch["action"], batch["next_image"], generator=self._noise)


def train_critic(critic: Critic, sources: Sequence[str | Path], config: TrainConfig, out_dir: Path,
                 fingerprint: str, seed: int = 0, run_config: Any = None) -> FitResult:
    dataset = image_rows(sources, "critic", CRITIC_COLUMNS)

    def load(path: Path) -> None:
        critic.load_state_dict(Critic.from_pretrained(path, device=critic.device).state_dict())

    return fit(CriticObjective(critic), dataset, config, out_dir, stack_rows, fingerprint,
               save=critic.save_pretrained, load=load, seed=seed, run_config=run_config)


def train_dynamics(dynamics: DiffusionDynamics, sources: Sequence[str | Path], config: TrainConfig, out_dir: Path,
                   fingerprint: str, seed: int = 0, run_config: Any = None) -> FitResult:
    dataset = image_rows(sources, "dynamics", DYNAMICS_COLUMNS)

    def load(path: Path) -> None:
        dynamics.unet.load_state_dict(DiffusionDynamics.from_pretrained(path, device=dynamics.device).unet.state_dict())

    result = fit(DynamicsObjective(dynamics, seed), dataset, config, out_dir, stack_rows, fingerprint,
                 save=dynamics.save_pretrained, load=load, seed=seed, run_config=run_config)
    dynamics.unet.eval()
    return result


@torch.no_grad()
def trigger_examples(policy: VLMPolicy, source: str | Path, batch_size: int = 32,
                     limit: int | None = None) -> tuple[torch.Tensor, torch.Tensor, list[str]]:
    """(hidden states e_t (N, D), labels (N,), proposals) of `policy` on stored propose rows.

    e_t is the last-layer state of the proposal's last output token; the label is 1
    when the proposal equals the expert's action (section 3.4).
    """
    rows = ImageDataset(source, "propose", columns=["task", "goal_image", "image", "history", "expert_action"])
    count = len(rows) if limit is None else min(limit, len(rows))
    hidden, labels, proposals = [], [], []
    for start in range(0, count, batch_size):
        batch = [rows[i] for i in range(start, min(start + batch_size, count))]
        contexts = [Context(r["goal_image"], r["image"], list(r["history"]), task_colors(r["task"])) for r in batch]
        top = [p.actions[0] for p in policy.propose(contexts, width=1)]
        hidden.append(policy.hidden_state(contexts, top).cpu())  # (b, D)
        labels += [float(a == r["expert_action"]) for a, r in zip(top, batch)]
        proposals += top
    return torch.cat(hidden), torch.tensor(labels), proposals


def train_trigger(trigger: Trigger, hidden: torch.Tensor, labels: torch.Tensor, config: TrainConfig,
                  out_dir: Path, fingerprint: str, seed: int = 0, run_config: Any = None) -> FitResult:
    def load(path: Path) -> None:
        trigger.load_state_dict(Trigger.from_pretrained(path, device=trigger.device).state_dict())

    def collate(items):
        return torch.stack([h for h, _ in items]), torch.stack([y for _, y in items])

    return fit(TriggerObjective(trigger), TensorDataset(hidden, labels), config, out_dir, collate, fingerprint,
               save=trigger.save_pretrained, load=load, seed=seed, run_config=run_config)
