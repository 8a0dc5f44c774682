"""Post-training rollouts (Algorithm 1): the policy acts, the expert labels, Δd relabels.

Per step t of an episode: the learner proposes its top-K actions (a `RolloutPolicy`), the
most probable being a^L_t; the expert gives a*_t; a^L_t is executed with probability
`p_learner`, a*_t otherwise. After the episode ends (success or `max_steps`), every step yields

- `propose`: ((I_g, I_t), a*_t), with a^L_t and the executed a_t;
- `reflect` (ours): K rows ((I_g, I_t, Δd_k, plan_k), answer), one per proposed first
  action, as the planner's search asks at inference (`vgmr.data.search_plans`);
- `reflect_image` (ReflectVLM): the plan the trajectory executed from t, whoever chose it,
  cut at the episode's end, with the future image I_{t+H'} (the paper's relabelling);
- `critic`: (I_t, I_{t+H'}, I_g, plan, Δd) of the executed plan and of the K search plans;
- `dynamics`: the executed transitions.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from vgmr.data.search_plans import search_plan_rows
from vgmr.data.shards import Rows, collect_shards
from vgmr.data.trajectory import critic_rows, dynamics_rows, episode_rng, reflect_image_rows, run_episode, step_rows
from vgmr.env import AssemblyEnv, generate_task
from vgmr.models import Context, VLMPolicy


class RolloutPolicy(Protocol):
    """What a rollout needs of a learner: its top-`k` actions at an observation, best first.

    `obs` holds "image", "goal_image" and "colors"; `history` every executed action so far."""

    def candidates(self, obs: dict[str, Any], history: list[str], k: int) -> list[str]: ...


class PolicyCandidates:
    """A `RolloutPolicy` from a VLM: the top-k actions of its propose prompt."""

    def __init__(self, policy: VLMPolicy):
        self.policy = policy

    def candidates(self, obs: dict[str, Any], history: list[str], k: int) -> list[str]:
        context = Context(obs["goal_image"], obs["image"], list(history), list(obs["colors"]))
        return self.policy.propose([context], width=k)[0].actions


ROLLOUT_KINDS = ("propose", "reflect", "reflect_image", "critic", "dynamics")


def collect_rollouts(
    policy: RolloutPolicy,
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
    num_paths: int = 4,
    plan_noise_rate: float = 0.25,
) -> dict[str, Any] | None:
    """Roll `policy` out on `seeds` x configurations 0..n_configs-1 into `out_dir/<kind>/`.

    `seed` drives the p-coin and the env's failure draws, one generator per episode (so a
    resumed run equals an uninterrupted one for a deterministic policy). `policy_id`
    (e.g. the checkpoint's path and revision) goes into the params: another policy makes
    the shards stale. `num_paths` (K) and `plan_noise_rate` shape the search plans of the
    reflect and critic rows. Returns the manifest, or None when `max_shards` stopped it early.
    """
    if not 0.0 <= p_learner <= 1.0:
        raise ValueError(f"p_learner={p_learner}; allowed: 0 <= p_learner <= 1")
    if horizon < 1 or n_configs < 1 or shard_size < 1 or num_paths < 1:
        raise ValueError(f"horizon={horizon}, n_configs={n_configs}, shard_size={shard_size}, num_paths={num_paths}; "
                         "allowed: all >= 1")
    if not 0.0 <= plan_noise_rate <= 1.0:
        raise ValueError(f"plan_noise_rate={plan_noise_rate}; allowed: 0 <= plan_noise_rate <= 1")
    params = {
        "stage": "rollouts", "seeds": [int(s) for s in seeds], "n_configs": n_configs, "p_learner": p_learner,
        "horizon": horizon, "level": level, "image_size": image_size, "history_len": history_len,
        "failure_rate": failure_rate, "max_steps": max_steps, "seed": seed, "policy": policy_id,
        "num_paths": num_paths, "plan_noise_rate": plan_noise_rate,
    }

    def collect_task(task_seed: int) -> Rows:
        rows: Rows = {kind: [] for kind in ROLLOUT_KINDS}
        for config in range(n_configs):
            task = generate_task(task_seed, level, config)
            env = AssemblyEnv(task, image_size=image_size, failure_rate=failure_rate, max_steps=max_steps)
            rng = episode_rng(seed, task_seed, config)
            colors = list(task.colors)
            candidates: list[list[str]] = []  # the learner's top-K at each step

            def choose(obs: dict, history: list[str], expert_action: str) -> tuple[str, str, bool]:
                candidates.append(policy.candidates({**obs, "colors": colors}, history, num_paths))
                learner_action = candidates[-1][0]
                from_learner = bool(rng.random() < p_learner)
                return (learner_action if from_learner else expert_action), learner_action, from_learner

            traj = run_episode(env, choose, reset_seed=int(rng.integers(2**31)))
            # drawn after the episode, so the plans' noise leaves the executed trajectory unchanged
            search_reflect, search_critic = search_plan_rows(traj, candidates, history_len, horizon, rng,
                                                             plan_noise_rate, env.render_state)
            env.close()
            rows["propose"] += [
                {**row, "learner_action": traj.learner_actions[t], "action": traj.actions[t],
                 "from_learner": traj.from_learner[t]}
                for t, row in enumerate(step_rows(traj, history_len))
            ]
            rows["reflect"] += search_reflect
            rows["reflect_image"] += reflect_image_rows(traj, history_len, horizon)
            rows["critic"] += critic_rows(traj, horizon, source="rollouts") + search_critic
            rows["dynamics"] += dynamics_rows(traj)
        return rows

    return collect_shards(out_dir, params, list(seeds), shard_size, ROLLOUT_KINDS, collect_task,
                          desc="policy rollouts", max_shards=max_shards)
