"""Model latencies at the `default` sizes (untrained weights: latency does not depend on them).

VLM proposal (constrained beam search, W candidates) for 1 context and for K = 4 contexts
batched, and diffusion `imagine` per image in float32 and in the default's dtype; each the
median of a few timed runs after a warm-up run.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from typing import Callable

import numpy as np
import torch

from vgmr.config import Config, load_config
from vgmr.env.actions import COLORS
from vgmr.models import Context, DiffusionDynamics, VLMPolicy


def median_seconds(work: Callable[[], object], repeats: int) -> float:
    work()  # warm-up: first calls allocate and pick kernels
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def random_contexts(config: Config, count: int) -> tuple[np.ndarray, list[Context]]:
    """`count` contexts of random goal and current images at the config's size, and the
    2 * count images they are made of ((2K, H, W, 3) uint8)."""
    size = config.env.image_size
    images = np.random.default_rng(config.seed).integers(0, 256, (2 * count, size, size, 3), dtype=np.uint8)
    contexts = [Context(images[2 * i], images[2 * i + 1], ["pick up red", "insert red"], list(COLORS[:8]))
                for i in range(count)]
    return images, contexts


def run(repeats: int = 3, contexts: int = 4) -> list[tuple[str, float, str]]:
    config = load_config("default")
    size = config.env.image_size
    images, batch = random_contexts(config, contexts)
    policy = VLMPolicy(config.vlm, seed=config.seed)
    width = config.vlm.num_candidates
    one = median_seconds(lambda: policy.propose(batch[:1]), repeats)
    many = median_seconds(lambda: policy.propose(batch), repeats)

    rows = [
        (f"VLM propose, 1 context, W={width}, {size}px", 1000 * one, "ms"),
        (f"VLM propose, K={contexts} contexts batched, W={width}, {size}px", 1000 * many, "ms"),
    ]
    actions = ["pick up red"] * contexts
    steps = config.dynamics.num_inference_steps
    for dtype in dict.fromkeys(("float32", config.dynamics.dtype)):  # the reference, then the default's
        dynamics = DiffusionDynamics(dataclasses.replace(config.dynamics, dtype=dtype), seed=config.seed)
        generator = torch.Generator().manual_seed(config.seed)
        imagine = median_seconds(lambda: dynamics.imagine(images[:contexts], actions, generator=generator), repeats)
        rows.append((f"diffusion imagine per image (batch {contexts}, {steps} DDIM steps, {size}px, {dtype})",
                     1000 * imagine / contexts, "ms"))
    return rows
