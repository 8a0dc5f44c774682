"""Time per reflective step for K = 1, 4, 8 paths, batched versus one path at a time, and
ReflectVLM's step beside it.

Default sizes, untrained weights (latency does not depend on them), diffusion
dynamics and critic value, trigger off so that every step reflects; the median of
a few `act` calls after a warm-up. ReflectVLM imagines one greedy path of the same H.
"""

from __future__ import annotations

import dataclasses

from vgmr.agents.reflectvlm import ReflectVLMAgent
from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.benchmarks.models import median_seconds
from vgmr.config import load_config
from vgmr.env import AssemblyEnv, generate_task
from vgmr.models import Critic, DiffusionDynamics, VLMPolicy


def run(repeats: int = 3, paths: tuple[int, ...] = (1, 4, 8)) -> list[tuple[str, float, str]]:
    config = load_config("default")
    task = generate_task(0)
    env = AssemblyEnv(task, config=config.env)
    obs, _ = env.reset(seed=0)
    obs = {**obs, "colors": list(task.colors)}
    policy = VLMPolicy(config.vlm, seed=config.seed)
    dynamics = DiffusionDynamics(config.dynamics, seed=config.seed)
    critic = Critic(config.critic, seed=config.seed)
    reflectvlm_agent = ReflectVLMAgent(policy, dynamics, config.planner.horizon)
    reflectvlm = median_seconds(lambda: reflectvlm_agent.act(obs, []), repeats)
    rows = [(f"ReflectVLM step (H={config.planner.horizon}, one greedy path)", reflectvlm, "s")]
    for k in paths:
        seconds = {}
        for batched in (True, False):
            planner = dataclasses.replace(config.planner, num_paths=k, use_trigger=False, batched=batched)
            agent = ValueGuidedAgent(policy, dynamics, planner, critic=critic)
            seconds[batched] = median_seconds(lambda: agent.act(obs, []), repeats)
        h, w = config.planner.horizon, config.planner.beam_width
        rows += [
            (f"reflective step, K={k} paths (H={h}, W={w}), batched", seconds[True], "s"),
            (f"reflective step, K={k} paths (H={h}, W={w}), one path at a time", seconds[False], "s"),
            (f"batching speed-up at K={k}", seconds[False] / seconds[True], "x"),
            (f"reflective step at K={k}, batched, over ReflectVLM's step", seconds[True] / reflectvlm, "x"),
        ]
    env.close()
    return rows
