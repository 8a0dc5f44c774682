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
from vgmr.data import ImageDataset, read_dataset
from vgmr.data.shards import collect_shards
from vgmr.env import State, Task
from vgmr.models import Context, Critic, Trigger, VLMPolicy
from vgmr.models.dynamics import DiffusionDynamics
from vgmr.models.validity import ValidityModel, action_validity
from vgmr.training.loop import FitResult, fit
from vgmr.training.policy import task_colors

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
    dataset = image_rows(sources, "demos", VALIDITY_COLUMNS)

    def load(path: Path) -> None:
        model.load_state_dict(ValidityModel.from_pretrained(path, device=model.device).state_dict())

    return fit(ValidityObjective(model), dataset, config, out_dir, validity_batch, fingerprint,
               save=model.save_pretrained, load=load, seed=seed, run_config=run_config)


TRIGGER_INPUTS = ("task_seed", "config", "step", "task", "goal_image", "image", "history", "expert_action")


@torch.no_grad()
def trigger_rows(policy: VLMPolicy, rows: Sequence[dict[str, Any]], batch_size: int = 32) -> list[dict[str, Any]]:
    """Trigger dataset rows of `policy` on propose rows: e_t, the proposal and its label.

    e_t is the last-layer state of the proposal's last output token; the label is 1
    when the proposal equals the expert's action (section 3.4).
    """
    out = []
    for start in range(0, len(rows), batch_size):
        batch = rows[start:start + batch_size]
        contexts = [Context(r["goal_image"], r["image"], list(r["history"]), task_colors(r["task"])) for r in batch]
        top = [p.actions[0] for p in policy.propose(contexts, width=1)]
        hidden = policy.hidden_state(contexts, top).float().cpu().numpy()  # (b, D)
        out += [{"task_seed": r["task_seed"], "config": r["config"], "step": r["step"], "hidden": h.tolist(),
                 "proposal": a, "expert_action": r["expert_action"], "label": int(a == r["expert_action"])}
                for r, a, h in zip(batch, top, hidden)]
    return out


def collect_trigger_data(policy: VLMPolicy, propose_source: Path, out_dir: Path, params: dict[str, Any],
                         shard_size: int) -> dict[str, Any]:
    """The trigger dataset of `policy` on every stored propose row, sharded by task seed and
    resumable like the other collections (`params` names the policy and the rollouts)."""
    propose = ImageDataset(propose_source, "propose", columns=TRIGGER_INPUTS)
    by_seed: dict[int, list[int]] = {}
    for index, seed in enumerate(read_dataset(propose_source, "propose", columns=["task_seed"]).column(0).to_pylist()):
        by_seed.setdefault(seed, []).append(index)

    def collect_task(seed: int) -> dict[str, list[dict[str, Any]]]:
        return {"trigger": trigger_rows(policy, [propose[i] for i in by_seed[seed]])}

    return collect_shards(out_dir, params, sorted(by_seed), shard_size, ["trigger"], collect_task, "trigger data")


def trigger_tensors(source: str | Path) -> tuple[torch.Tensor, torch.Tensor]:
    """(hidden states e_t (N, D), labels (N,)) of a stored trigger dataset."""
    table = read_dataset(source, "trigger", columns=["hidden", "label"])
    hidden = torch.tensor(np.array(table.column("hidden").to_pylist(), dtype=np.float32))  # (N, D)
    return hidden, torch.tensor(table.column("label").to_pylist(), dtype=torch.float32)


def train_trigger(trigger: Trigger, hidden: torch.Tensor, labels: torch.Tensor, config: TrainConfig,
                  out_dir: Path, fingerprint: str, seed: int = 0, run_config: Any = None) -> FitResult:
    def load(path: Path) -> None:
        trigger.load_state_dict(Trigger.from_pretrained(path, device=trigger.device).state_dict())

    def collate(items):
        return torch.stack([h for h, _ in items]), torch.stack([y for _, y in items])

    return fit(TriggerObjective(trigger), TensorDataset(hidden, labels), config, out_dir, collate, fingerprint,
               save=trigger.save_pretrained, load=load, seed=seed, run_config=run_config)
