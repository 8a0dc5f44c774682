"""Training the critic (MSE on Δd), the trigger (eq. 6), the diffusion dynamics (DDPM loss) and the
validity model (BCE on the rules' verdicts).

Each has an objective module (forward(batch) -> loss, so `fit` can run it through
accelerate) and a function that builds its examples from the stored datasets.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import ConcatDataset, Dataset, TensorDataset

from vgmr.config import TrainConfig
from vgmr.data import ImageDataset
from vgmr.env import State, Task
from vgmr.models import Critic, Trigger
from vgmr.models.dynamics import DiffusionDynamics
from vgmr.models.validity import ValidityModel, action_validity
from vgmr.training.loop import FitResult, fit

CRITIC_COLUMNS = ("image", "future_image", "goal_image", "plan", "delta_d")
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
        return self.critic.loss(batch["image"], batch["future_image"], batch["goal_image"], batch["delta_d"],
                                plans=batch["plan"])


class TriggerObjective(torch.nn.Module):
    """Eq. 6 in training; on validation (eval mode), the error at p = 0.5 when `trigger.early_stop` is
    "accuracy" (the paper's choice of the best epoch), else eq. 6 again."""

    def __init__(self, trigger: Trigger):
        super().__init__()
        self.trigger = trigger

    def forward(self, batch: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        features, labels = batch
        logits = self.trigger(features)  # (B,)
        if not self.training and self.trigger.config.early_stop == "accuracy":
            return ((logits >= 0).float() != labels.to(logits.device)).float().mean()
        return self.trigger.loss(logits, labels)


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
    return _fit_checkpointed(critic, CriticObjective(critic), dataset, stack_rows, config, out_dir, fingerprint,
                             seed, run_config)


def _fit_checkpointed(model: Any, objective: torch.nn.Module, dataset: Dataset, collate: Any, config: TrainConfig,
                      out_dir: Path, fingerprint: str, seed: int, run_config: Any) -> FitResult:
    """`fit` for a `CheckpointedModule`: its checkpoints are written and read back by its own class."""
    def load(path: Path) -> None:
        model.load_state_dict(type(model).from_pretrained(path, device=model.device).state_dict())

    return fit(objective, dataset, config, out_dir, collate, fingerprint, save=model.save_pretrained, load=load,
               seed=seed, run_config=run_config)


def train_dynamics(dynamics: DiffusionDynamics, sources: Sequence[str | Path], config: TrainConfig, out_dir: Path,
                   fingerprint: str, seed: int = 0, run_config: Any = None) -> FitResult:
    dataset = image_rows(sources, "dynamics", DYNAMICS_COLUMNS)

    def load(path: Path) -> None:
        dynamics.unet.load_state_dict(DiffusionDynamics.from_pretrained(path, device=dynamics.device).unet.state_dict())

    result = fit(DynamicsObjective(dynamics, seed), dataset, config, out_dir, stack_rows, fingerprint,
                 save=dynamics.save_pretrained, load=load, seed=seed, run_config=run_config)
    dynamics.unet.eval()
    return result


VALIDITY_COLUMNS = ("task", "state", "image", "goal_image")


@functools.lru_cache(maxsize=4096)
def _task(task_json: str) -> Task:
    return Task.from_json(task_json)


def validity_batch(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Stored board rows (task, state, images) -> images, goals and the rules' verdicts on every action."""
    verdicts = [action_validity(_task(r["task"]), State.from_dict(json.loads(r["state"]))) for r in rows]
    return {"image": np.stack([r["image"] for r in rows]), "goal_image": np.stack([r["goal_image"] for r in rows]),
            "accepted": np.stack([a for a, _ in verdicts]), "scored": np.stack([s for _, s in verdicts])}


class ValidityObjective(torch.nn.Module):
    def __init__(self, model: ValidityModel):
        super().__init__()
        self.model = model

    def forward(self, batch: dict[str, np.ndarray]) -> torch.Tensor:
        return self.model.loss(batch["image"], batch["goal_image"], batch["accepted"], batch["scored"])


def train_validity(model: ValidityModel, sources: Sequence[str | Path], config: TrainConfig, out_dir: Path,
                   fingerprint: str, seed: int = 0, run_config: Any = None) -> FitResult:
    dataset = image_rows(sources, "boards", VALIDITY_COLUMNS)
    return _fit_checkpointed(model, ValidityObjective(model), dataset, validity_batch, config, out_dir, fingerprint,
                             seed, run_config)


def trigger_examples(trigger: Trigger, rows: Sequence[dict[str, Any]]) -> tuple[torch.Tensor, torch.Tensor]:
    """(what `trigger` reads of each proposal (N, input_size), its labels (N,)) of closed-loop trigger rows
    (`vgmr.evaluation.trigger_diagnostics.read_trigger_states`): 1 where the proposal is optimal, or,
    with `trigger.label` "expert", where it equals the expert's action."""
    hidden = torch.as_tensor(np.stack([row["hidden"] for row in rows])) if trigger.reads_hidden else None  # (N, D)
    features = trigger.features(hidden, [row["log_probs"] for row in rows]).cpu()  # (N, F)
    label = "optimal" if trigger.config.label == "optimal" else "equals_expert"
    return features, torch.tensor([float(row[label]) for row in rows])


def train_trigger(trigger: Trigger, rows: Sequence[dict[str, Any]], config: TrainConfig, out_dir: Path,
                  fingerprint: str, seed: int = 0, run_config: Any = None) -> FitResult:
    """Eq. 6 on `trigger_examples` of `rows`, the best epoch chosen by `trigger.early_stop`."""
    features, labels = trigger_examples(trigger, rows)

    def load(path: Path) -> None:
        trigger.load_state_dict(Trigger.from_pretrained(path, device=trigger.device).state_dict())

    def collate(items):
        return torch.stack([x for x, _ in items]), torch.stack([y for _, y in items])

    return fit(TriggerObjective(trigger), TensorDataset(features, labels), config, out_dir, collate, fingerprint,
               save=trigger.save_pretrained, load=load, seed=seed, run_config=run_config)
