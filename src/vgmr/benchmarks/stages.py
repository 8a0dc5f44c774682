"""One training step of every model stage at the `default` sizes, in one process with every thread.

A step is the forward pass, the backward pass and an AdamW step on a batch of the stage's
`batch_size`, on random inputs of the stage's shapes (the time does not depend on the values).
Beside the VLM's step: building its batch (tokenising the prompts, the image processor) and the
vision tower's share (its forward and backward alone). Beside pre-training's and the dynamics'
steps: the same step in bfloat16 (`train_*.precision`), a lever only CPUs with bfloat16 matrix
units gain from, the two precisions' steps taking turns. Beside the validity model's: reading a
batch of its stored rows back (noisy expert episodes rendered and written as a parquet shard
first, then decoded row by row as training reads them, with the rules' verdicts). Where
`results/default/training.json` records a finished training of the stage, its rows and epochs at
this step time give the stage's projected training time alone, against the seconds it recorded
(validation passes and data loading not counted in the projection).

The VLM steps above use short propose examples. Pre-training's own batches are timed too: expert
episodes of a few train boards, stored as the demos stage stores them and read back, as propose
examples and as describe examples (which pre-training draws on half the perception rows), with
their tokens a sequence.
"""

from __future__ import annotations

import json
import math
import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.data import Dataset

from vgmr.benchmarks.models import median_seconds, random_contexts
from vgmr.config import Config, load_config
from vgmr.data import collect_demos
from vgmr.data.io import ImageDataset, write_shard
from vgmr.data.validity import board_rows
from vgmr.env import AssemblyEnv, generate_task
from vgmr.models import ACTIONS, Critic, DiffusionDynamics, ValidityModel, VLMPolicy
from vgmr.seeds import load_seeds
from vgmr.training.components import VALIDITY_COLUMNS, validity_batch
from vgmr.training.policy import PolicyExamples, SceneExamples
from vgmr.training.vision import PerceptionObjective

RECORD = Path("results/default/training.json")


def _timed_step(parameters, loss: Callable[[], torch.Tensor], lr: float, repeats: int) -> float:
    return _timed_steps_in_turn(parameters, {"": loss}, lr, repeats)[""]


def _timed_steps_in_turn(parameters, losses: dict[str, Callable[[], torch.Tensor]], lr: float,
                         repeats: int) -> dict[str, float]:
    """Median seconds of a training step on each of `losses`, their steps taking turns, so that a host
    whose speed drifts (a shared one) slows each alike and their ratio holds."""
    optimizer = torch.optim.AdamW(list(parameters), lr=lr)

    def step(loss: Callable[[], torch.Tensor]) -> None:
        optimizer.zero_grad()
        loss().backward()
        optimizer.step()

    for loss in losses.values():
        step(loss)  # warm-up: first calls allocate and pick kernels
    times: dict[str, list[float]] = {name: [] for name in losses}
    for _ in range(repeats):
        for name, loss in losses.items():
            start = time.perf_counter()
            step(loss)
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(values) for name, values in times.items()}


def _in_bfloat16(loss: Callable[[], torch.Tensor]) -> Callable[[], torch.Tensor]:
    """`loss` under bfloat16 autocast, as a stage with `precision = "bfloat16"` trains on a CPU whose matrix
    units take bfloat16 (AVX-512 BF16, AMX). Elsewhere torch emulates them: this step shows how much slower,
    and why training falls back to float32 there (`vgmr.training.loop.trained_precision`)."""

    def autocast_loss() -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return loss()
    return autocast_loss


def _images(config: Config, count: int, seed: int) -> np.ndarray:
    size = config.env.image_size
    return np.random.default_rng(seed).integers(0, 256, (count, size, size, 3), dtype=np.uint8)  # (B, H, W, 3)


def _stored_board_rows(config: Config, count: int) -> ImageDataset:
    """At least `count` validity rows of noisy expert episodes, written to a parquet shard and read back lazily."""
    rows, seed = [], 0
    while len(rows) < count:
        env = AssemblyEnv(generate_task(seed, config.env.level), config=config.env)
        rows += board_rows(env, np.random.default_rng(seed), config.data.validity_noise_rate)
        env.close()
        seed += 1
    with tempfile.TemporaryDirectory(prefix="vgmr-bench-") as folder:
        shard = write_shard(rows, Path(folder) / "boards" / "shard-00000.parquet", "boards")
        return ImageDataset(shard.parent, "boards", columns=list(VALIDITY_COLUMNS))  # read into memory here


def _stored_pretraining_examples(config: Config, tasks: int) -> dict[str, Dataset]:
    """Propose and describe examples of expert episodes on the first `tasks` train boards (configuration 0), with
    the demos stage's noise and retries, written as it writes them and read back lazily."""
    data, env = config.data, config.env
    with tempfile.TemporaryDirectory(prefix="vgmr-bench-") as folder:
        collect_demos(load_seeds("train")[:tasks], 1, folder, level=env.level, image_size=env.image_size,
                      history_len=data.history_len, horizon=data.horizon, shard_size=data.shard_size,
                      noise_rate=data.demo_noise_rate, retry_rate=data.demo_retry_rate, max_steps=env.max_steps,
                      seed=config.seed, kinds=("demos",))
        demos = Path(folder) / "demos"
        # both read their rows into memory here, before the folder goes
        return {"propose": PolicyExamples(demos, "demos"), "describe": SceneExamples(demos, 1.0, seed=config.seed)}


def pretraining_batches(config: Config, policy: VLMPolicy, repeats: int,
                        tasks: int = 4) -> list[tuple[str, float, str]]:
    """For stored propose and describe examples: seconds to read a batch of `train_policy.batch_size`, to build
    its inputs, and a training step on it, and its tokens a sequence."""
    rows, n = [], config.train_policy.batch_size
    for kind, dataset in _stored_pretraining_examples(config, tasks).items():
        indices = [i % len(dataset) for i in range(n)]
        rows.append((f"pretrain, stored {kind} examples: read a batch",
                     median_seconds(lambda: [dataset[i] for i in indices], repeats), "s"))
        contexts, answers = (list(column) for column in zip(*(dataset[i] for i in indices)))
        rows.append((f"pretrain, stored {kind} examples: build the batch",
                     median_seconds(lambda: policy.build_inputs(contexts, answers), repeats), "s"))
        batch = policy.build_inputs(contexts, answers)
        rows.append((f"pretrain, stored {kind} examples: tokens a sequence", batch["input_ids"].shape[1], "tokens"))
        rows.append((f"pretrain, stored {kind} examples: training step", _timed_step(
            policy.model.parameters(), lambda: policy.loss(batch), config.train_policy.lr, repeats), "s"))
    return rows


def stage_steps(config: Config, repeats: int = 5) -> dict[str, float]:
    """Seconds per training step of each stage (and of the VLM's parts) at `config`'s sizes."""
    seconds = {}
    policy = VLMPolicy(config.vlm, seed=config.seed)
    for stage, train in (("pretrain", config.train_policy), ("posttrain", config.train_posttrain)):
        contexts = random_contexts(config, train.batch_size)[1]
        seconds[f"{stage}: build the batch"] = median_seconds(
            lambda: policy.build_inputs(contexts, ["pick up blue"] * len(contexts)), repeats)
        batch = policy.build_inputs(contexts, ["pick up blue"] * len(contexts))
        losses = {stage: lambda: policy.loss(batch)}
        if stage == "pretrain":
            losses["pretrain: in bfloat16 autocast"] = _in_bfloat16(losses[stage])
        seconds |= _timed_steps_in_turn(policy.model.parameters(), losses, train.lr, repeats)
    tower, pixels = policy.vision_tower, batch["pixel_values"]  # (2B, 3, S, S): every image of the last batch
    seconds["posttrain: vision tower alone"] = _timed_step(
        tower.parameters(), lambda: tower(pixel_values=pixels).last_hidden_state.mean(), config.train_posttrain.lr,
        repeats)

    perception, n = PerceptionObjective(policy), config.train_vision.batch_size
    goals, currents = _images(config, n, 1), _images(config, n, 2)
    seconds["vision"] = _timed_step(perception.parameters(),
                                    lambda: perception.predict({"goal_image": goals, "image": currents})[0].mean(),
                                    config.train_vision.lr, repeats)

    n = config.train_critic.batch_size
    critic = Critic(config.critic, seed=config.seed)
    images, plans = _images(config, 3 * n, 3), [["pick up red", "insert red"]] * n
    seconds["critic"] = _timed_step(critic.parameters(), lambda: critic.loss(
        images[:n], images[n:2 * n], images[2 * n:], np.ones(n), plans=plans if critic.reads_plan else None),
        config.train_critic.lr, repeats)

    n = config.train_dynamics.batch_size
    dynamics, images = DiffusionDynamics(config.dynamics, seed=config.seed), _images(config, 2 * n, 4)
    noise = torch.Generator().manual_seed(config.seed)

    def dynamics_loss() -> torch.Tensor:
        return dynamics.loss(images[:n], ["insert red"] * n, images[n:], generator=noise)

    seconds |= _timed_steps_in_turn(
        dynamics.unet.parameters(), {"dynamics": dynamics_loss, "dynamics: in bfloat16 autocast": _in_bfloat16(
            dynamics_loss)}, config.train_dynamics.lr, repeats)

    n = config.train_validity.batch_size
    rows = _stored_board_rows(config, n)
    seconds["validity: read a batch of stored rows"] = median_seconds(
        lambda: validity_batch([rows[i] for i in range(n)]), repeats)
    validity, images = ValidityModel(config.validity, seed=config.seed), _images(config, 2 * n, 5)
    verdicts = np.ones((n, len(ACTIONS)), dtype=bool)
    seconds["validity"] = _timed_step(validity.parameters(), lambda: validity.loss(
        images[:n], images[n:], verdicts, verdicts), config.train_validity.lr, repeats)
    return seconds


def projected_seconds(config: Config, stage: str, step: float, record: dict) -> tuple[float, float] | None:
    """(projected training seconds alone, recorded seconds) of a stage that `record` holds, else None."""
    entry = record.get("stages", {}).get(stage)
    if not entry or not entry.get("n_train"):
        return None
    train = getattr(config, {"pretrain": "train_policy", "reflectvlm": "train_posttrain"}.get(stage, f"train_{stage}"))
    steps = math.ceil(entry["n_train"] / train.batch_size) * len(entry["epochs"])
    return steps * step, entry["seconds"]


def run(repeats: int = 5) -> list[tuple[str, float, str]]:
    config = load_config("default")
    seconds = stage_steps(config, repeats)
    rows = [(f"training step, {name}", value, "s") for name, value in seconds.items()]
    rows += pretraining_batches(config, VLMPolicy(config.vlm, seed=config.seed), repeats)
    record = json.loads(RECORD.read_text()) if RECORD.is_file() else {}
    for stage in ("vision", "pretrain", "posttrain", "reflectvlm", "critic", "dynamics", "validity"):
        projection = projected_seconds(config, stage, seconds["posttrain" if stage == "reflectvlm" else stage], record)
        if projection:
            rows.append((f"{stage}: projected alone at the recorded rows and epochs "
                         f"(recorded {projection[1] / 60:.0f} min)", projection[0] / 60, "min"))
    return rows
