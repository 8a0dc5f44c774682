"""VLM training throughput at the `default` sizes: one thread, every thread, and processes
of one thread each side by side (whether independent stages gain from running in parallel).

Each figure is training examples a second (forward, backward, AdamW step on a batch of
`train_policy.batch_size` propose examples), the median of a few timed steps after warm-up.
"""

from __future__ import annotations

import multiprocessing
import os

import torch

from vgmr.benchmarks.models import median_seconds, random_contexts
from vgmr.config import load_config
from vgmr.models import VLMPolicy


def examples_per_second(threads: int, steps: int = 4) -> float:
    torch.set_num_threads(threads)
    config = load_config("default")
    batch_size = config.train_policy.batch_size
    policy = VLMPolicy(config.vlm, seed=config.seed)
    batch = policy.build_inputs(random_contexts(config, batch_size)[1], ["pick up blue"] * batch_size)
    optimizer = torch.optim.AdamW(policy.model.parameters(), lr=config.train_policy.lr)

    def step() -> None:
        optimizer.zero_grad()
        policy.loss(batch).backward()
        optimizer.step()

    return batch_size / median_seconds(step, steps)


def run() -> list[tuple[str, float, str]]:
    cores = os.cpu_count() or 1
    rows = [("VLM training, 1 process x 1 thread", examples_per_second(1), "examples/s")]
    if cores > 1:
        rows.append((f"VLM training, 1 process x {cores} threads", examples_per_second(cores), "examples/s"))
        with multiprocessing.get_context("spawn").Pool(cores) as pool:
            each = pool.map(examples_per_second, [1] * cores)
        rows.append((f"VLM training, {cores} processes x 1 thread side by side (sum)", sum(each), "examples/s"))
    return rows
