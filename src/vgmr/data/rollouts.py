"""Post-training rollouts (Algorithm 1): the policy acts, the expert labels, Δd relabels.

Per step t of an episode: the learner proposes a^L_t from `policy.act(obs, history)` (a `vgmr.agents.Agent`), the
expert gives a*_t; a^L_t is executed with probability `p_learner`, a*_t otherwise. After
the episode ends (success or `max_steps`), every step yields

- `propose`: ((I_g, I_t), a*_t), with a^L_t and the executed a_t;
- `reflect` (ours): ((I_g, I_t, Δd^(H), a_{t:t+H'-1}), a*_t), the plan being the actions
  the trajectory executed from t, whoever chose them, cut at the episode's end;
- `reflect_image` (ReflectVLM): the same plan with the future image I_{t+H'} instead of
  Δd, from the same rollouts (one round for both, as the paper compares them);
- `critic`: (I_t, I_{t+H'}, I_g, Δd); `dynamics`: the executed transitions.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vgmr.data.shards import Rows, collect_shards
from vgmr.data.trajectory import critic_rows, dynamics_rows, episode_rng, reflect_rows, run_episode, step_rows
from vgmr.agents.base import Agent
from vgmr.env import AssemblyEnv, generate_task

ROLLOUT_KINDS = ("propose", "reflect", "reflect_image", "critic", "dynamics")


def collect_rollouts(
    policy: Agent,
    seeds: Sequence[int],
    n_configs: int,
    out_dir: str | Path,
    p_learner: float = 0.5,
    horizon: int = 5,
    level: str = "hard",
    image_size: int = 96,
    history_len: int = 8,
    failure_rate: float = 0.0,
    max_steps: int = 50,
    shard_size: int = 20,
    seed: int = 0,
    policy_id: str = "",
    max_shards: int | None = None,
) -> dict[str, Any] | None:
    """Roll `policy` out on `seeds` x configurations 0..n_configs-1 into `out_dir/<kind>/`.

    `seed` drives the p-coin and the env's failure draws, one generator per episode (so a
    resumed run equals an uninterrupted one for a deterministic policy). `policy_id`
    (e.g. the checkpoint's path and revision) goes into the params: another policy makes
    the shards stale. Returns the manifest, or None when `max_shards` stopped it early.
    """
    if not 0.0 <= p_learner <= 1.0:
        raise ValueError(f"p_learner={p_learner}; allowed: 0 <= p_learner <= 1")
    if horizon < 1 or n_configs < 1 or shard_size < 1:
        raise ValueError(f"horizon={horizon}, n_configs={n_configs}, shard_size={shard_size}; allowed: all >= 1")
    params = {
        "stage": "rollouts", "seeds": [int(s) for s in seeds], "n_configs": n_configs, "p_learner": p_learner,
        "horizon": horizon, "level": level, "image_size": image_size, "history_len": history_len,
        "failure_rate": failure_rate, "max_steps": max_steps, "seed": seed, "policy": policy_id,
    }

    def collect_task(task_seed: int) -> Rows:
        rows: Rows = {kind: [] for kind in ROLLOUT_KINDS}
        for config in range(n_configs):
            task = generate_task(task_seed, level, config)
            env = AssemblyEnv(task, image_size=image_size, failure_rate=failure_rate, max_steps=max_steps)
            rng = episode_rng(seed, task_seed, config)
            colors = list(task.colors)

            def choose(obs: dict, history: list[str], expert_action: str) -> tuple[str, str, bool]:
                learner_action, _ = policy.act({**obs, "colors": colors}, history)
                from_learner = bool(rng.random() < p_learner)
                return (learner_action if from_learner else expert_action), learner_action, from_learner

            traj = run_episode(env, choose, reset_seed=int(rng.integers(2**31)))
            env.close()
            rows["propose"] += [
                {**row, "learner_action": traj.learner_actions[t], "action": traj.actions[t],
                 "from_learner": traj.from_learner[t]}
                for t, row in enumerate(step_rows(traj, history_len))
            ]
            rows["reflect"] += reflect_rows(traj, history_len, horizon, with_image=False)
            rows["reflect_image"] += reflect_rows(traj, history_len, horizon, with_image=True)
            rows["critic"] += critic_rows(traj, horizon, source="rollouts")
            rows["dynamics"] += dynamics_rows(traj)
        return rows

    return collect_shards(out_dir, params, list(seeds), shard_size, ROLLOUT_KINDS, collect_task,
                          desc="policy rollouts", max_shards=max_shards)
