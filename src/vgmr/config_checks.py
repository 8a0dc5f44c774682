"""`validate(config)`: every field of every section typed and in range, and the sections agreeing.

Each field has its declared type (`vgmr.typed`) and, unless it is in `FREE`, a bound in
`BOUNDS`; rules that tie fields together follow. A value no component could run with is a
`ValueError` naming the field, the value and what is allowed. Works on the `vgmr.config`
dataclasses through their fields and type hints, so it imports nothing from that module.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import typing
from collections.abc import Callable
from typing import Any

from vgmr.typed import typed

LEVELS = ("medium", "hard")
SCHEDULES = ("constant", "cosine")
AGGREGATIONS = ("decode", "best_of_n", "majority")
VALUES = ("critic", "oracle")
DTYPES = ("float32", "bfloat16", "float16")
TRAINING_PRECISIONS = ("float32", "bfloat16")
PREDICTION_TYPES = ("epsilon", "v_prediction", "sample", "change")
DESCRIBE_SOURCES = ("demos", "perception")
TRIGGER_INPUTS = ("hidden", "confidence", "hidden+confidence")
TRIGGER_LABELS = ("optimal", "expert")
TRAIN_SECTIONS = ("train_vision", "train_policy", "train_posttrain", "train_critic", "train_trigger", "train_dynamics",
                  "train_validity", "train_gate_perception")

Bound = tuple[Callable[[Any], bool], str]


def _at_least(low: float) -> Bound:
    return (lambda v: v >= low), f">= {low}"


def _rate(low_open: bool = False, high_open: bool = False) -> Bound:
    """A share in [0, 1], with either end open."""
    low, high = ("<" if low_open else "<="), ("<" if high_open else "<=")
    return ((lambda v: (v > 0 if low_open else v >= 0) and (v < 1 if high_open else v <= 1)),
            f"0 {low} {{name}} {high} 1")


def _one_of(options: tuple[str, ...]) -> Bound:
    return (lambda v: v in options), ", ".join(options)


def _sizes() -> Bound:
    return (lambda v: len(v) >= 1 and min(v) >= 1), "a non-empty list of integers >= 1"


POSITIVE, NON_NEGATIVE = _at_least(1), _at_least(0)
ABOVE_ZERO: Bound = (lambda v: v > 0), "> 0"

FREE = {"vlm.pretrained_dir", "dynamics.pretrained_dir", "zero_shot.model", "planner.sigma", "planner.use_trigger",
        "planner.avoid_refused", "planner.replay_observed", "planner.never_confident_when_refused_or_tried",
        "planner.batched", "dynamics.gate_refusals", "critic.reads_future", "validity.order_pick_ups"}
"""fields any value of their type fits (paths, a name, a threshold on Δd, switches)"""

TRAIN_BOUNDS: dict[str, Bound] = {
    "batch_size": POSITIVE, "lr": ABOVE_ZERO, "weight_decay": NON_NEGATIVE, "schedule": _one_of(SCHEDULES),
    "warmup_steps": NON_NEGATIVE, "max_epochs": POSITIVE, "patience": POSITIVE,
    "val_fraction": _rate(low_open=True, high_open=True), "max_minutes": NON_NEGATIVE, "checkpoint_every": NON_NEGATIVE,
    "precision": _one_of(TRAINING_PRECISIONS),
}

BOUNDS: dict[str, Bound] = {
    "scale": _one_of(("smoke", "default", "paper")), "seed": (NON_NEGATIVE[0], "a non-negative integer"),
    "env.level": _one_of(LEVELS), "env.image_size": ((lambda v: 16 <= v <= 128), "16 to 128 pixels"),
    "env.failure_rate": _rate(high_open=True), "env.max_steps": (POSITIVE[0], "a positive number of steps"),
    **{f"vlm.{name}": POSITIVE for name in ("image_size", "patch_size", "vision_layers", "vision_width", "vision_heads",
                                            "text_layers", "text_width", "text_heads", "num_candidates")},
    "vlm.history_len": NON_NEGATIVE, "vlm.dtype": _one_of(DTYPES),
    "vlm.prompt_format": ((lambda v: "{prompt}" in v), "a string containing {prompt}"),
    "critic.image_size": POSITIVE, "critic.depths": _sizes(), "critic.hidden_sizes": _sizes(),
    "critic.embedding_size": POSITIVE, "critic.plan_embedding_size": NON_NEGATIVE,
    "trigger.in_features": POSITIVE, "trigger.hidden_size": POSITIVE, "trigger.positive_weight": ABOVE_ZERO,
    "trigger.threshold": _rate(low_open=True, high_open=True), "trigger.inputs": _one_of(TRIGGER_INPUTS),
    "trigger.label": _one_of(TRIGGER_LABELS), "trigger.early_stop": _one_of(("accuracy", "loss")),
    **{f"dynamics.{name}": POSITIVE for name in ("image_size", "layers_per_block", "num_train_timesteps",
                                                 "num_inference_steps")},
    "dynamics.block_out_channels": _sizes(), "dynamics.prediction_type": _one_of(PREDICTION_TYPES),
    "dynamics.cond_dropout": _rate(high_open=True), "dynamics.guidance_scale": _at_least(1),
    "dynamics.changed_weight": _at_least(1),
    "dynamics.image_guidance_scale": _at_least(1), "dynamics.dtype": _one_of(DTYPES),
    "validity.image_size": POSITIVE, "validity.depths": _sizes(), "validity.hidden_sizes": _sizes(),
    "validity.embedding_size": POSITIVE, "validity.threshold": _rate(low_open=True, high_open=True),
    "validity.insert_threshold": _rate(high_open=True),
    **{f"data.{name}": POSITIVE for name in ("n_train_tasks", "n_configs", "n_perception_tasks", "n_rollout_tasks",
                                             "n_rollout_configs", "horizon", "shard_size", "n_validity_tasks",
                                             "n_validity_configs", "n_trigger_tasks")},
    **{f"data.{name}": _rate() for name in ("branch_rate", "p_learner", "describe_rate", "plan_noise_rate")},
    **{f"data.{name}": _rate(high_open=True) for name in ("demo_failure_rate", "demo_noise_rate", "demo_retry_rate",
                                                          "branch_failure_rate", "validity_noise_rate")},
    "data.history_len": NON_NEGATIVE, "data.n_gate_boards": NON_NEGATIVE,
    "data.describe_source": _one_of(DESCRIBE_SOURCES),
    "data.replay_rate": _rate(low_open=True),
    **{f"planner.{name}": POSITIVE for name in ("num_paths", "beam_width", "horizon", "n_base", "mcts_simulations")},
    **{f"planner.{name}": NON_NEGATIVE for name in ("alpha1", "alpha2", "gamma", "tie_margin", "mcts_exploration")},
    "planner.plausibility": _rate(high_open=True), "planner.aggregation": _one_of(AGGREGATIONS),
    "planner.value": _one_of(VALUES),
    "zero_shot.base_url": ((lambda v: v == "" or v.startswith(("http://", "https://"))),
                           "empty, or a URL starting with http:// or https://"),
    "zero_shot.api_key_env": ((lambda v: re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", v) is not None),
                              "the name of an environment variable"),
    "zero_shot.timeout_s": ABOVE_ZERO,
    **{f"{section}.{name}": bound for section in TRAIN_SECTIONS for name, bound in TRAIN_BOUNDS.items()},
    # max_epochs=0 skips the vision stage
    "train_vision.max_epochs": (NON_NEGATIVE[0], ">= 0 (0 skips the vision stage)"),
}
"""per `section.field` (or top-level field): the test its value must pass and how the allowed values read
({name} stands for the field's name)"""


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """Each field of the dataclass `cls` with its declared type (the annotations are strings)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def leaves(config: Any) -> list[tuple[str, Any, str]]:
    """(section or None, object holding the field, field name) for every field of `config`, sections expanded."""
    result = []
    for name, kind in field_types(type(config)).items():
        if dataclasses.is_dataclass(kind):
            result += [(name, getattr(config, name), inner) for inner in field_types(kind)]
        else:
            result.append((None, config, name))
    return result


def validate(config: Any) -> None:
    """Type every field (converting what fits: "False" to False, "12" to 12) and check its bound,
    then the rules that tie sections together."""
    for section, holder, name in leaves(config):
        key = f"{section}.{name}" if section else name
        value = typed(key, getattr(holder, name), field_types(type(holder))[name])
        setattr(holder, name, value)
        if key in BOUNDS and not BOUNDS[key][0](value):
            raise ValueError(f"{key}={value!r}; allowed: {BOUNDS[key][1].replace('{name}', name)}")
    _check_models(config)
    _check_data(config)
    planner = config.planner
    if planner.n_base > planner.num_paths:
        raise ValueError(f"planner.n_base={planner.n_base}; allowed: 1 to planner.num_paths={planner.num_paths}")
    if planner.horizon != config.data.horizon:
        # "3 steps closer" must mean the same to the policy in training and in planning
        raise ValueError(f"planner.horizon={planner.horizon} but data.horizon={config.data.horizon}: the "
                         "reflect prompt's Δd is an H-step advantage; allowed: equal horizons")


def _check_models(config: Any) -> None:
    """The model sections: sizes that fit together and with the env's images."""
    vlm, critic, trigger, dynamics = config.vlm, config.critic, config.trigger, config.dynamics
    size = config.env.image_size
    for name, section in (("vlm", vlm), ("critic", critic), ("dynamics", dynamics)):
        if section.image_size != size and not getattr(section, "pretrained_dir", ""):
            raise ValueError(f"{name}.image_size={section.image_size}; allowed: env.image_size={size} (set both)")
    if vlm.image_size % vlm.patch_size and not vlm.pretrained_dir:
        raise ValueError(f"vlm.patch_size={vlm.patch_size}; allowed: a divisor of vlm.image_size={vlm.image_size}")
    for part in ("vision", "text"):
        width, heads = getattr(vlm, f"{part}_width"), getattr(vlm, f"{part}_heads")
        if width % heads:
            raise ValueError(f"vlm.{part}_heads={heads}; allowed: a divisor of vlm.{part}_width={width}")
    if config.validity.insert_threshold > 0 and (vlm.pretrained_dir or config.train_vision.max_epochs == 0):
        raise ValueError(f"validity.insert_threshold={config.validity.insert_threshold}; allowed: 0 without the vision "
                         "stage (vlm.pretrained_dir set, or train_vision.max_epochs=0), whose perception head it reads")
    if trigger.in_features != vlm.text_width and not vlm.pretrained_dir:
        raise ValueError(f"trigger.in_features={trigger.in_features}; allowed: vlm.text_width={vlm.text_width}")
    if len(critic.depths) != len(critic.hidden_sizes):
        raise ValueError(f"critic.depths={critic.depths} and critic.hidden_sizes={critic.hidden_sizes}: "
                         "allowed: one width per stage")
    if dynamics.image_size % 2 ** (len(dynamics.block_out_channels) - 1):
        raise ValueError(f"dynamics.image_size={dynamics.image_size}; allowed: divisible by "
                         f"2^(levels-1)={2 ** (len(dynamics.block_out_channels) - 1)}")
    if dynamics.num_inference_steps > dynamics.num_train_timesteps:
        raise ValueError(f"dynamics.num_inference_steps={dynamics.num_inference_steps}; allowed: at most "
                         f"dynamics.num_train_timesteps={dynamics.num_train_timesteps}")


def _check_data(config: Any) -> None:
    """The data section against the others: a history long enough for the prompts, boards for describing."""
    data = config.data
    if data.history_len < config.vlm.history_len:
        raise ValueError(f"data.history_len={data.history_len}; allowed: >= vlm.history_len={config.vlm.history_len}")
    if data.describe_source == "perception" and (config.vlm.pretrained_dir or config.train_vision.max_epochs == 0):
        raise ValueError("data.describe_source='perception' needs the vision stage's boards; allowed only with "
                         "train_vision.max_epochs > 0 and no vlm.pretrained_dir")
