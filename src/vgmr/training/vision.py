"""Pre-training the VLM's vision tower on per-piece labels: the stage LLaVA inherits from CLIP.

LLaVA-1.5 starts from a CLIP tower pre-trained on web images. The tiny LLaVA of `default`
has none, and cross-entropy on the answer tokens alone does not teach a from-scratch tower
to read the goal's stacking order: the pre-trained policy read goal-order pairs at chance
and never named a blocking piece (results/default/probes/README.md). This stage trains the
tower first, on the demonstrations' own images, with dense labels from each row's task and
state (`perception_labels`):

- goal image: for every ordered pair of the task's pieces, whether the first must go in
  before the second (the dependency DAG's ancestor relation, which the goal image shows as
  which piece lies on which);
- current image: every palette colour's placement: absent, inserted, upright, lying, or in hand
  upright or lying; and whether it blocks (an inserted piece that must come out).

The heads carry the labels: VLM pre-training starts from the tower alone
(`VLMPolicy.load_vision_tower`) and trains it further with the rest of the model, while the
tower as trained here and its head stay a model of their own (`vgmr.models.perception`), which
`train_gate_perception` trains further on more boards for the refusal gate to ask about the
goal's order.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import ConcatDataset, Dataset

from vgmr.config import TrainConfig, VLMConfig
from vgmr.data import ImageDataset
from vgmr.env import COLORS, Expert, State, Task
from vgmr.models import VLMPolicy
from vgmr.models.common import seeded
from vgmr.models.perception import COLOR_INDEX, PLACEMENT_CLASSES, Perception
from vgmr.training.loop import FitResult, fit

MASKED = -1
"""label of an ordered pair that is not two pieces of the task (no loss, not scored)"""


def perception_labels(expert: Expert, state: State) -> dict[str, np.ndarray]:
    """Dense labels of one (goal image, current image) pair, indexed by palette colour.

    before: (C, C) float, 1 where piece i must go in before piece j, else 0; placement: (C,)
    int, indices into PLACEMENT_CLASSES; blocking: (C,) float, 1 for an inserted piece that
    must come out (`Expert.blockers`). Entries of colours the task lacks (and the diagonal of
    `before`) are MASKED.
    """
    task, index = expert.task, COLOR_INDEX
    before = np.full((len(COLORS), len(COLORS)), MASKED, np.float32)
    placement = np.zeros(len(COLORS), np.int64)
    blocking = np.full(len(COLORS), MASKED, np.float32)
    blockers = set(expert.blockers(state))
    for color, where in state.placements:
        i = index[color]
        placement[i] = PLACEMENT_CLASSES.index(f"held {where}" if state.held == color else where)
        blocking[i] = float(color in blockers)
        for earlier in task.colors:
            if earlier != color:
                before[index[earlier], i] = float(earlier in task.ancestors[color])
    return {"before": before, "placement": placement, "blocking": blocking}


@lru_cache(maxsize=4096)
def _expert(task_json: str) -> Expert:
    return Expert(Task.from_json(task_json))  # demos repeat a task's JSON on every row of its episodes


class PerceptionExamples(Dataset):
    """The (goal image, current image) pairs of `source`'s rows of `kind` (the demos, or boards) with
    `perception_labels`."""

    def __init__(self, source: str | Path, kind: str = "demos"):
        self.rows = ImageDataset(source, kind, columns=("task", "state", "goal_image", "image"))

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int) -> dict[str, Any]:
        row = self.rows[index]
        labels = perception_labels(_expert(row["task"]), State.from_dict(json.loads(row["state"])))
        return {"goal_image": row["goal_image"], "image": row["image"], **labels}


class PerceptionObjective(Perception):
    """The VLM's vision tower, a `PerceptionHead` on its patch tokens, and the labels' losses."""

    def forward(self, batch: dict[str, Any]) -> torch.Tensor:
        before_logits, placement_logits, blocking_logits = self.predict(batch)
        device = before_logits.device
        before, blocking = (torch.as_tensor(batch[k], device=device) for k in ("before", "blocking"))
        placement = torch.as_tensor(batch["placement"], device=device)  # (B, C)
        known, present = before != MASKED, blocking != MASKED
        return (F.binary_cross_entropy_with_logits(before_logits[known], before[known])
                + F.cross_entropy(placement_logits.flatten(0, 1), placement.flatten())
                + F.binary_cross_entropy_with_logits(blocking_logits[present], blocking[present]))


def collate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    return {key: np.stack([row[key] for row in rows]) for key in rows[0]}


@torch.no_grad()
def perception_accuracy(perception: Perception, dataset: Dataset, batch_size: int = 128) -> dict[str, float]:
    """Accuracy of the head on `dataset`: the direction of every dependent pair (one piece of
    it must go in before the other), the placement of every piece of the task, and the recall
    and precision of the blocking pieces."""
    perception.eval()
    hits = dict.fromkeys(("dependency_pairs", "placements", "blocking_recall", "blocking_precision"), 0)
    totals = dict(hits)
    for start in range(0, len(dataset), batch_size):
        batch = collate([dataset[i] for i in range(start, min(start + batch_size, len(dataset)))])
        before_logits, placement_logits, blocking_logits = (t.cpu().numpy() for t in perception.predict(batch))
        before, placement, blocking = batch["before"], batch["placement"], batch["blocking"]
        dependent = (before == 1) | (before.transpose(0, 2, 1) == 1)  # (B, C, C)
        said_blocking = (blocking_logits > 0) & (blocking != MASKED)
        for name, right, scored in (
            ("dependency_pairs", (before_logits > 0) == (before == 1), dependent),
            ("placements", placement_logits.argmax(-1) == placement, placement > 0),
            ("blocking_recall", said_blocking, blocking == 1),
            ("blocking_precision", blocking == 1, said_blocking),
        ):
            hits[name] += int(right[scored].sum())
            totals[name] += int(scored.sum())
    return {name: round(hits[name] / totals[name], 4) if totals[name] else float("nan") for name in hits}


def train_vision(policy: VLMPolicy, source: str | Path, config: TrainConfig, out_dir: str | Path,
                 fingerprint: str, seed: int = 0, run_config: Any = None) -> FitResult:
    """Fit `policy`'s vision tower on the perception labels of the demos in `source`."""
    with seeded(seed):
        objective = PerceptionObjective(policy)
    return fit(objective, PerceptionExamples(source), config, out_dir, collate, fingerprint,
               save=objective.save_pretrained, load=objective.load_pretrained, seed=seed, run_config=run_config)


def train_gate_perception(vlm: VLMConfig, vision: str | Path, sources: list[tuple[str | Path, str]],
                          config: TrainConfig, out_dir: str | Path, fingerprint: str, seed: int = 0,
                          run_config: Any = None) -> FitResult:
    """Fit the vision stage's tower and head (its checkpoint `vision`) further on the rows of `sources`,
    (folder, kind) pairs: the refusal gate's perception head (`vgmr.data.gate_boards` says why)."""
    objective = PerceptionObjective(VLMPolicy(vlm))
    objective.load_pretrained(vision)  # every weight: the tower and the head
    examples = ConcatDataset([PerceptionExamples(source, kind) for source, kind in sources])
    return fit(objective, examples, config, out_dir, collate, fingerprint, save=objective.save_pretrained,
               load=objective.load_pretrained, seed=seed, run_config=run_config)
