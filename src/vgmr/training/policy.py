"""VLM policy training (eq. 1): cross-entropy on the answer tokens of propose and reflect examples.

Pre-training uses the expert demonstrations (propose examples). Post-training uses
D ∪ D_1: the demonstrations plus the rollouts' propose rows and their reflect rows
(ours: K search plans + Δd each, answered with the plan's first action when it is optimal,
else a*_t; ReflectVLM: the executed plan + future image, answered with a*_t).
Both may add describe examples (`SceneExamples`) on a share of the demonstration rows;
post-training may replay a seeded share of D (`seeded_share`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import ConcatDataset, Dataset, Subset

from vgmr.config import TrainConfig
from vgmr.data import ImageDataset
from vgmr.env import Expert, State, Task
from vgmr.models import Context, VLMPolicy, describe_scene
from vgmr.training.loop import FitResult, fit

# Which columns each dataset kind needs to build a Context and its answer.
KIND_COLUMNS = {
    "demos": ("task", "goal_image", "image", "history", "expert_action"),
    "propose": ("task", "goal_image", "image", "history", "expert_action"),
    "reflect": ("task", "goal_image", "image", "history", "answer", "plan", "delta_d"),
    "reflect_image": ("task", "goal_image", "image", "history", "expert_action", "plan", "future_image"),
}


def task_colors(task_json: str) -> list[str]:
    return [piece["color"] for piece in json.loads(task_json)["pieces"]]


class PolicyExamples(Dataset):
    """(Context, answer) pairs from one stored dataset kind, images decoded on access."""

    def __init__(self, source: str | Path, kind: str):
        if kind not in KIND_COLUMNS:
            raise ValueError(f"kind {kind!r} has no policy examples; allowed: {', '.join(KIND_COLUMNS)}")
        self.rows = ImageDataset(source, kind, columns=KIND_COLUMNS[kind])
        self.kind = kind

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int) -> tuple[Context, str]:
        row = self.rows[index]
        context = Context(
            goal_image=row["goal_image"], image=row["image"], history=list(row["history"]),
            colors=task_colors(row["task"]), plan=row.get("plan"), delta_d=row.get("delta_d"),
            future_image=row.get("future_image"),
        )
        return context, row["answer" if self.kind == "reflect" else "expert_action"]


class SceneExamples(Dataset):
    """Describe examples on a seeded share `rate` of the demonstration rows: the same two
    images, answered with which pieces are off the board, the piece in hand, the pieces that
    block and the goal's stacking order (`describe_scene`, from the row's task and state)."""

    def __init__(self, source: str | Path, rate: float, seed: int = 0):
        if not 0 < rate <= 1:
            raise ValueError(f"describe rate {rate}; allowed: 0 < rate <= 1")
        self.rows = ImageDataset(source, "demos", columns=("task", "state", "goal_image", "image"))
        chosen = torch.rand(len(self.rows), generator=torch.Generator().manual_seed(seed)) < rate
        self.indices = chosen.nonzero().flatten().tolist()

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, index: int) -> tuple[Context, str]:
        row = self.rows[self.indices[index]]
        task = Task.from_json(row["task"])
        context = Context(goal_image=row["goal_image"], image=row["image"], colors=list(task.colors), describe=True)
        return context, describe_scene(Expert(task), State.from_dict(json.loads(row["state"])))


def examples(sources: Sequence[tuple[str | Path, str]]) -> Dataset:
    """The union of (directory, kind) sources, e.g. D ∪ D_1 for post-training."""
    return ConcatDataset([PolicyExamples(path, kind) for path, kind in sources])


def seeded_share(dataset: Dataset, rate: float, seed: int = 0) -> Dataset:
    """A seeded subset of round(rate * len) examples of `dataset` (at least one); all of it at rate 1."""
    if not 0 < rate <= 1:
        raise ValueError(f"share {rate}; allowed: 0 < rate <= 1")
    if rate == 1:
        return dataset
    count = max(1, round(rate * len(dataset)))
    chosen = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(seed))[:count]
    return Subset(dataset, chosen.sort().values.tolist())


class PolicyObjective(torch.nn.Module):
    """Eq. 1's cross-entropy as a module, so that accelerate wraps every forward pass."""

    def __init__(self, policy: VLMPolicy):
        super().__init__()
        self.model = policy.model
        self._policy = policy  # not a Module: kept out of the parameter tree

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self._policy.loss(batch)


def train_policy(
    policy: VLMPolicy,
    dataset: Dataset,
    config: TrainConfig,
    out_dir: str | Path,
    fingerprint: str,
    seed: int = 0,
    run_config: Any = None,
) -> FitResult:
    """Fit `policy` on (Context, answer) examples; its best checkpoint is `out_dir/best`."""

    def collate(items: list[tuple[Context, str]]) -> dict[str, torch.Tensor]:
        contexts, answers = zip(*items)
        return policy.build_inputs(list(contexts), list(answers))

    def load(path: Path) -> None:
        policy.model.load_state_dict(VLMPolicy.from_pretrained(path, device=policy.device).model.state_dict())

    return fit(PolicyObjective(policy), dataset, config, out_dir, collate, fingerprint,
               save=policy.save_pretrained, load=load, seed=seed, run_config=run_config)
