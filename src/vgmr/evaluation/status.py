"""`vgmr status`: which models and episode files of a scale are current, and which are stale.

A training stage is current when its checkpoint (trained, else shipped) was trained with the
config sections that stage reads as they are now, and every stage it depends on is current.
An episode file is current when its run record equals the record its method would be run
with now (`agent_record`: config sections, checkpoint fingerprints, weight digests). The
check needs no datasets, so a fresh clone can tell whether its shipped models and committed
episodes match the code.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from vgmr.agents.catalogue import METHODS, agent_record
from vgmr.config import Config, with_added_fields
from vgmr.errors import InputError
from vgmr.evaluation.episode_files import whole_path
from vgmr.evaluation.harness import as_now, record_changes, run_records
from vgmr.models.store import CheckpointStore

# What each trained stage's fingerprint reads: config sections or fields (model sections by
# their training fields), and the stages whose outputs it trains on. The data fields are
# those of the collections it trains on (demos, the vision stage's boards, the rollouts, the
# trigger's closed-loop states, the validity model's boards).
_ENV = ("env.level", "env.image_size", "env.max_steps")
_DEMOS = tuple(f"data.{name}" for name in (
    "n_train_tasks", "n_configs", "history_len", "horizon", "shard_size", "demo_failure_rate", "branch_rate",
    "branch_failure_rate", "demo_noise_rate", "demo_retry_rate"))
_PERCEPTION = tuple(f"data.{name}" for name in ("n_perception_tasks", "history_len", "horizon", "shard_size",
                                                 "demo_noise_rate"))
_DESCRIBE = ("data.describe_rate", "data.describe_source", *_PERCEPTION)
_ROLLOUTS = (*_DEMOS, *tuple(f"data.{name}" for name in (
    "n_rollout_tasks", "n_rollout_configs", "p_learner", "plan_noise_rate")), "planner.num_paths")
_TRIGGER = ("data.n_trigger_tasks", "data.n_train_tasks", "data.n_rollout_tasks", "planner.num_paths",
            "planner.beam_width", "vlm.history_len")
"""what the trigger's closed-loop states depend on besides the env (`Pipeline.trigger_data_params`)"""
STAGE_INPUTS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "vision": ((*_ENV, *_PERCEPTION, "vlm", "train_vision"), ()),
    "pretrain": ((*_ENV, *_DEMOS, *_DESCRIBE, "vlm", "train_policy"), ("vision",)),
    "posttrain": ((*_ENV, *_ROLLOUTS, *_DESCRIBE, "data.replay_rate", "vlm", "train_posttrain"), ("pretrain",)),
    "reflectvlm": ((*_ENV, *_ROLLOUTS, *_DESCRIBE, "data.replay_rate", "vlm", "train_posttrain"), ("pretrain",)),
    "critic": ((*_ENV, *_ROLLOUTS, "critic", "train_critic"), ("pretrain",)),
    "trigger": ((*_ENV, *_TRIGGER, "trigger", "train_trigger"), ("posttrain",)),
    "dynamics": ((*_ENV, *_ROLLOUTS, "dynamics", "train_dynamics"), ("pretrain",)),
    "validity": ((*_ENV, "data.n_validity_tasks", "data.n_validity_configs", "data.validity_noise_rate", "validity",
                  "train_validity"), ()),
    "gate_perception": ((*_ENV, *_PERCEPTION, "data.n_gate_boards", "vlm", "train_gate_perception"), ("vision",)),
}


def _reads(config: dict[str, Any], name: str) -> Any:
    """What a stage reads of `name` ("section" or "section.field"): a model section without
    its inference fields, which change how a model is used and not its weights."""
    section, _, field = name.partition(".")
    values = config.get(section)
    if not isinstance(values, dict) or field:
        return values.get(field) if isinstance(values, dict) else values
    skip = getattr(SECTION_CLASSES.get(section), "INFERENCE_FIELDS", ())
    return {key: value for key, value in values.items() if key not in skip}


SECTION_CLASSES = {f.name: f.default_factory for f in dataclasses.fields(Config)
                   if f.default_factory is not dataclasses.MISSING}


def stage_status(store: CheckpointStore) -> dict[str, str]:
    """{stage: "current", "current (shipped)", "stale: <why>" or "missing"} for every trained stage."""
    now = store.config.to_dict()
    status: dict[str, str] = {}
    for stage, (reads, upstream) in STAGE_INPUTS.items():
        if not store.has_model(stage):
            status[stage] = "missing"
            continue
        trained_with = with_added_fields(store.record(stage).get("config", {}))
        changed = [name for name in (*reads, "seed") if _reads(trained_with, name) != _reads(now, name)]
        stale_inputs = [name for name in upstream if not status[name].startswith("current")]
        why = ([f"config {', '.join(changed)} changed"] if changed else []) + \
              ([f"{', '.join(stale_inputs)} not current"] if stale_inputs else [])
        if why:
            status[stage] = "stale: " + "; ".join(why)
        else:
            status[stage] = "current (shipped)" if store.is_shipped(stage) else "current"
    return status


def episode_status(store: CheckpointStore, episodes: Path) -> dict[str, str]:
    """{episode file name: "current" | "stale: <why>"} for every `<method>_<dynamics>.csv` in `episodes`
    (not the parts of a split evaluation, which are merged into it)."""
    return {csv.name: file_status(store, csv) for csv in sorted(episodes.glob("*.csv")) if whole_path(csv) == csv}


def file_status(store: CheckpointStore, csv: Path) -> str:
    """"current" when the episode file `csv`'s run record is the one its method would run with now, else
    "stale: <why>"."""
    method, _, dynamics = csv.stem.rpartition("_")
    if method not in METHODS:
        return f"stale: {method!r} is no method of the catalogue"
    try:
        kept = as_now(run_records(csv)[f"{method}/{dynamics}"]["record"])
        now = agent_record(method, dynamics, store, seed=store.config.seed)
    except FileNotFoundError:
        return "stale: a model it runs is missing (see above)"
    except (InputError, KeyError, ValueError) as error:
        return f"stale: no usable run record ({error})"
    # a record older than weight digests has none: it matches only a method that loads no model
    changed = [key for key in ("config", "models", "weights", "seed") if record_changes(kept.get(key), now.get(key))]
    return f"stale: {', '.join(changed)} changed" if changed else "current"


def report(store: CheckpointStore, episodes: Path) -> tuple[str, bool]:
    """The status as text, and whether everything is current."""
    stages, files = stage_status(store), episode_status(store, episodes)
    lines = [f"models of {store.config.scale} (trained under {store.trained_root}, else shipped under "
             f"{store.shipped_root}):"]
    lines += _aligned(stages)
    lines += [f"episodes in {episodes}:"]
    lines += _aligned(files) or ["  none"]
    current = all(v.startswith("current") for v in (*stages.values(), *files.values()))
    return "\n".join(lines), current


def _aligned(statuses: dict[str, str]) -> list[str]:
    """One indented line per name, the statuses in one column after the longest name."""
    width = max(map(len, statuses), default=0)
    return [f"  {name:<{width}} {value}" for name, value in statuses.items()]
