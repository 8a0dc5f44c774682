"""VLM training throughput at the `default` sizes: one thread, every thread, and processes
of one thread each side by side (whether independent stages gain from running in parallel).

Each figure is training examples a second (forward, backward, AdamW step on a batch of
`train_policy.batch_size` propose examples), the median of a few timed steps after warm-up.
"""

from __future__ import annotations

import multiprocessing
import os
import statistics
import time

import numpy as np
import torch

from vgmr.config import load_config
from vgmr.env.actions import COLORS
from vgmr.models import Context, VLMPolicy


def examples_per_second(threads: int, steps: int = 4) -> float:
    torch.set_num_threads(threads)
    config = load_config("default")
    size, batch_size = config.env.image_size, config.train_policy.batch_size
    rng = np.random.default_rng(config.seed)
    images = rng.integers(0, 256, (2 * batch_size, size, size, 3), dtype=np.uint8)  # (2B, H, W, 3)
    contexts = [Context(images[2 * i], images[2 * i + 1], ["pick up red", "insert red"], list(COLORS[:8]))
                for i in range(batch_size)]
    policy = VLMPolicy(config.vlm, seed=config.seed)
    batch = policy.build_inputs(contexts, ["pick up blue"] * batch_size)
    optimizer = torch.optim.AdamW(policy.model.parameters(), lr=config.train_policy.lr)

    def step() -> None:
        optimizer.zero_grad()
        policy.loss(batch).backward()
        optimizer.step()

    step()  # warm-up
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return batch_size / statistics.median(times)


def run() -> list[tuple[str, float, str]]:
    cores = os.cpu_count() or 1
    rows = [("VLM training, 1 process x 1 thread", examples_per_second(1), "examples/s")]
    if cores > 1:
        rows.append((f"VLM training, 1 process x {cores} threads", examples_per_second(cores), "examples/s"))
        with multiprocessing.get_context("spawn").Pool(cores) as pool:
            each = pool.map(examples_per_second, [1] * cores)
        rows.append((f"VLM training, {cores} processes x 1 thread side by side (sum)", sum(each), "examples/s"))
    return rows
