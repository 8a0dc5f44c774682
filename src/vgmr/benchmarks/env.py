"""Environment throughput: expert-driven steps per second, rendering included."""

from __future__ import annotations

import time

from vgmr.config import load_config
from vgmr.env import AssemblyEnv, Expert, generate_task


def run(n_tasks: int = 20) -> list[tuple[str, float, str]]:
    config = load_config("default")
    envs = [AssemblyEnv(generate_task(seed), config=config.env) for seed in range(n_tasks)]
    steps, start = 0, time.perf_counter()
    for env in envs:
        env.reset(seed=0)
        expert, done = Expert(env.task), False
        while not done:
            _, _, terminated, truncated, _ = env.step(expert.act(env.get_state()))
            steps, done = steps + 1, terminated or truncated
    seconds = time.perf_counter() - start
    start = time.perf_counter()
    for env in envs:
        env.render_state(env.get_state())
    render_ms = 1000 * (time.perf_counter() - start) / len(envs)
    for env in envs:
        env.close()
    size = config.env.image_size
    return [
        (f"env steps/s, expert actions, {size}px rendering", steps / seconds, "steps/s"),
        (f"render one {size}px frame", render_ms, "ms"),
    ]
