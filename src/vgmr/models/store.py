"""The checkpoint store: where the trained model of a stage is, and loading it.

A stage's model is the one trained under `<results>/<scale>/checkpoints/<stage>/` when
that training finished, else the one shipped with the repository under
`checkpoints/<scale>/<stage>/`. Either holds `best/` (the weights and their config) and
`done.json` (the fingerprint of the training config and data, written last).
The training pipeline writes the first; agents, evaluation and notebooks read through
the store, so a fresh clone runs every figure from the shipped models without training.

The fingerprint says what a model was trained from; `weights_digest` says which weights
are on the disk, so that a run record tells a damaged or replaced model from the one
trained. Loading refuses weights that hold NaN or inf, naming the file.
"""

from __future__ import annotations

import functools
import hashlib
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch
from safetensors import safe_open

from vgmr.config import Config, with_inference_fields
from vgmr.errors import InputError, read_json
from vgmr.models.critic import Critic
from vgmr.models.dynamics import DiffusionDynamics
from vgmr.models.perception import Perception
from vgmr.models.trigger import Trigger
from vgmr.models.validity import RefusalGate, ValidityModel
from vgmr.models.vlm import VLMPolicy
from vgmr.provenance import REPO_ROOT

SHIPPED_ROOT = REPO_ROOT / "checkpoints"
DONE = "done.json"
WEIGHTS = "*.safetensors"
"""the weight files of a checkpoint, at any depth under best/ (the dynamics keep theirs in unet/)"""

T = TypeVar("T")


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

    def has_model(self, stage: str) -> bool:
        """Whether `stage` has finished training here or ships a finished checkpoint."""
        return any((root / stage / DONE).is_file() for root in (self.trained_root, self.shipped_root))

    def is_shipped(self, stage: str) -> bool:
        return self.stage_dir(stage).parent == self.shipped_root

    def record(self, stage: str) -> dict[str, Any]:
        """The stage's `done.json`: fingerprint, training config, result, git revision."""
        return read_json(self.stage_dir(stage) / DONE, self._remedy(stage))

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

    def weights_digest(self, stage: str) -> str:
        """A short sha256 of the weight files of the stage's `best/` (their paths and bytes)."""
        best = self.stage_dir(stage) / "best"
        digest = hashlib.sha256()
        for file in sorted(best.rglob(WEIGHTS)):
            digest.update(f"{file.relative_to(best)}\0{_file_digest(*_identity(file))}\0".encode())
        return digest.hexdigest()[:16]

    def load_policy(self, stage: str) -> VLMPolicy:
        """A trained policy: "pretrain", "posttrain" or "reflectvlm"."""
        return self._load(stage, lambda best: VLMPolicy.from_pretrained(best, config=self.config.vlm))

    def load_critic(self) -> Critic:
        return self._load("critic", Critic.from_pretrained)

    def load_trigger(self) -> Trigger:
        """The trained trigger, exiting at this configuration's threshold."""
        trigger = self._load("trigger", Trigger.from_pretrained)
        trigger.config = with_inference_fields(trigger.config, self.config.trigger)
        return trigger

    def load_dynamics(self, gate: bool | None = None) -> DiffusionDynamics | RefusalGate:
        """The trained dynamics, sampling with this configuration's steps, guidance and dtype; behind
        the validity model's gate when `gate` (by default `dynamics.gate_refusals`) is on."""
        load = functools.partial(DiffusionDynamics.from_pretrained, run=self.config.dynamics)
        dynamics = self._load("dynamics", load)
        gate = self.config.dynamics.gate_refusals if gate is None else gate
        if not gate:
            return dynamics
        reads_order = self.config.validity.insert_threshold > 0
        return RefusalGate(dynamics, self.load_validity(), self.load_perception("gate_perception") if reads_order
                           else None)

    def load_validity(self) -> ValidityModel:
        """The trained validity model, deciding at this configuration's threshold."""
        model = self._load("validity", ValidityModel.from_pretrained)
        model.config = with_inference_fields(model.config, self.config.validity)
        return model

    def load_perception(self, stage: str) -> Perception:
        """A vision tower and perception head (`vgmr.models.perception`): the refusal gate's ("gate_perception"),
        or the vision stage's, which the policies start from ("vision")."""
        if stage not in ("gate_perception", "vision"):
            raise ValueError(f"stage={stage!r}; allowed: 'gate_perception', 'vision'")
        return self._load(stage, lambda best: Perception.from_pretrained(best, self.config.vlm))

    def _load(self, stage: str, loader: Callable[[Path], T]) -> T:
        """`loader(best)` after checking that every weight file of `best/` holds finite values; a
        damaged checkpoint is an `InputError` naming the file and what to do."""
        best = self.stage_dir(stage) / "best"
        for file in sorted(best.rglob(WEIGHTS)):
            problem = _weights_problem(*_identity(file))
            if problem:
                raise InputError(f"{file}: {problem}; {self._remedy(stage)}")
        try:
            return loader(best)
        except (OSError, ValueError) as error:  # the loaders name the file in their message
            raise InputError(f"{error}; {self._remedy(stage)}") from error

    def _remedy(self, stage: str) -> str:
        if self.stage_dir(stage).parent == self.shipped_root:
            return (f"restore the shipped model (git checkout {self.shipped_root / stage}) "
                    f"or train one: vgmr train {stage}")
        return f"train it again: delete {self.trained_dir(stage)} and run vgmr train {stage}"


def _identity(file: Path) -> tuple[str, tuple[int, ...]]:
    """What the caches below are keyed on, so that a file replaced or rewritten in place is read again."""
    stat = file.stat()
    return str(file), (stat.st_ino, stat.st_size, stat.st_mtime_ns, stat.st_ctime_ns)


@functools.cache
def _file_digest(path: str, version: tuple[int, ...]) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


@functools.cache
def _weights_problem(path: str, version: tuple[int, ...]) -> str | None:
    """Why the safetensors file at `path` is unusable (unreadable, or a tensor with NaN or inf), or None."""
    try:
        with safe_open(path, framework="pt") as handle:
            for name in handle.keys():
                tensor = handle.get_tensor(name)
                if tensor.is_floating_point() and not torch.isfinite(tensor).all():
                    return f"tensor {name!r} holds NaN or inf values, so the weights are damaged"
    except Exception as error:  # safetensors raises its own error type for a damaged file
        return f"not a readable safetensors file ({type(error).__name__}: {error})"
    return None
