"""The checkpoint store: where the trained model of a stage is, and loading it.

A stage's model is the one trained under `<results>/<scale>/checkpoints/<stage>/` when
that training finished, else the one shipped with the repository under
`checkpoints/<scale>/<stage>/`. Either holds `best/` (the weights and their config) and
`done.json` (the fingerprint of the training config and data, written last).
The training pipeline writes the first; agents, evaluation and notebooks read through
the store, so a fresh clone runs every figure from the shipped models without training.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from vgmr.config import Config, with_inference_fields
from vgmr.models.critic import Critic
from vgmr.models.dynamics import DiffusionDynamics
from vgmr.models.trigger import Trigger
from vgmr.models.vlm import VLMPolicy
from vgmr.provenance import REPO_ROOT

SHIPPED_ROOT = REPO_ROOT / "checkpoints"
DONE = "done.json"


class CheckpointStore:
    """The models of one configuration, trained under `results` or shipped under `shipped`."""

    def __init__(self, config: Config, results: str | Path = "results", shipped: str | Path = SHIPPED_ROOT):
        self.config = config
        self.trained_root = Path(results) / config.scale / "checkpoints"
        self.shipped_root = Path(shipped) / config.scale

    def trained_dir(self, stage: str) -> Path:
        """Where the pipeline trains `stage` (its model may be unfinished or missing)."""
        return self.trained_root / stage

    def stage_dir(self, stage: str) -> Path:
        """The finished checkpoint of `stage`: the trained one, else the shipped one."""
        for root in (self.trained_root, self.shipped_root):
            if (root / stage / DONE).is_file():
                return root / stage
        raise FileNotFoundError(f"no finished {stage} checkpoint: neither {self.trained_root / stage / DONE} nor "
                                f"{self.shipped_root / stage / DONE} exists; run `vgmr train {stage}`")

    def is_shipped(self, stage: str) -> bool:
        return self.stage_dir(stage).parent == self.shipped_root

    def record(self, stage: str) -> dict[str, Any]:
        """The stage's `done.json`: fingerprint, training config, result, git revision."""
        path = self.stage_dir(stage) / DONE
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"{path} is not valid JSON ({error}); retrain with `vgmr train {stage}`") from None

    def fingerprint(self, stage: str) -> str:
        return self.record(stage)["fingerprint"]

    def ship(self, stage: str) -> Path:
        """Copy the trained model of `stage` (its `best/`, `done.json` and `metrics.csv`) to the
        shipped folder, replacing what was shipped there; the training state stays behind."""
        source, target = self.trained_dir(stage), self.shipped_root / stage
        if not (source / DONE).is_file():
            raise FileNotFoundError(f"{source / DONE} is missing: the {stage} stage has not finished training here")
        staging = target.with_name(f".{stage}.shipping")
        shutil.rmtree(staging, ignore_errors=True)
        shutil.copytree(source / "best", staging / "best")
        for name in ("metrics.csv", DONE):  # done.json last: a torn copy is never a finished one
            if (source / name).is_file():
                shutil.copy2(source / name, staging / name)
        shutil.rmtree(target, ignore_errors=True)
        staging.rename(target)
        return target

    def load_policy(self, stage: str) -> VLMPolicy:
        """A trained policy: "pretrain", "posttrain" or "reflectvlm"."""
        return VLMPolicy.from_pretrained(self.stage_dir(stage) / "best", config=self.config.vlm)

    def load_critic(self) -> Critic:
        return Critic.from_pretrained(self.stage_dir("critic") / "best")

    def load_trigger(self) -> Trigger:
        """The trained trigger, exiting at this configuration's threshold."""
        trigger = Trigger.from_pretrained(self.stage_dir("trigger") / "best")
        trigger.config = with_inference_fields(trigger.config, self.config.trigger)
        return trigger

    def load_dynamics(self) -> DiffusionDynamics:
        """The trained dynamics, sampling with this configuration's steps, guidance and dtype."""
        return DiffusionDynamics.from_pretrained(self.stage_dir("dynamics") / "best").sample_with(self.config.dynamics)
