"""Closed-loop evaluation: an agent on task seeds × initial configurations, one CSV row an episode.

Each row: method, dynamics, task_seed, config, success, steps, sec_per_step (the
agent's decision time, as in the paper's Fig. 4a), reflections, invalid actions,
fallbacks (steps where the agent's output was malformed and it fell back),
optimal steps (the action brought the goal one step closer) and how many of them
the proposal already gave (Fig. 2b), and `revisions`:
JSON of every step where reflection changed the proposal, with the true one-step
advantage d(s) - d(s') of the proposed and of the final action from the simulator.
The CSV is appended episode by episode, so an interrupted run loses at most the
episode in flight; finished episodes are skipped on restart.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from vgmr.agents.base import Agent
from vgmr.config import EnvConfig
from vgmr.env import ActionParseError, AssemblyEnv, Expert, State, Task, generate_task, parse_action
from vgmr.env.rules import transition

COLUMNS = (
    "method", "dynamics", "task_seed", "config", "success", "steps", "sec_per_step",
    "reflections", "invalid_actions", "fallbacks", "optimal_steps", "optimal_from_proposal", "revisions",
)


def one_step_advantage(task: Task, expert: Expert, state: State, action: str) -> int:
    """d(s) - d(s') for `action` at ε = 0; an invalid or malformed action leaves s' = s (0)."""
    try:
        nxt, _ = transition(task, state, parse_action(action, task.colors))
    except ActionParseError:
        return 0
    return expert.distance(state) - expert.distance(nxt)


def run_episode(agent: Agent, task: Task, env_config: EnvConfig, reset_seed: int = 0) -> dict[str, Any]:
    """One episode of at most `env_config.max_steps` steps; the row's measured fields."""
    env = AssemblyEnv(task, config=env_config)
    obs, _ = env.reset(seed=reset_seed)
    history: list[str] = []
    decision_seconds, reflections, invalid, fallbacks, revisions = 0.0, 0, 0, 0, []
    optimal, optimal_from_proposal = 0, 0
    done = False
    while not done:
        state = env.get_state()
        start = time.perf_counter()
        # "task" and "state" are the simulator's truth, for simulator dynamics, the oracle
        # value and MCTS only; the VLM, the critic and the trigger see the images.
        action, info = agent.act({**obs, "colors": list(task.colors), "task": task, "state": state}, list(history))
        decision_seconds += time.perf_counter() - start
        reflections += bool(info.get("reflected"))
        fallbacks += "fallback" in info
        proposed = info.get("proposed", action)
        advantage = one_step_advantage(task, env.expert, state, action)
        # An action that brings the goal one step closer is on an optimal plan (d is optimal).
        optimal += advantage == 1
        optimal_from_proposal += advantage == 1 and action == proposed
        if info.get("reflected") and proposed != action:
            revisions.append({
                "step": len(history), "proposed": proposed, "final": action,
                "advantage_proposed": one_step_advantage(task, env.expert, state, proposed),
                "advantage_final": advantage,
            })
        obs, _, terminated, truncated, step_info = env.step(action)
        invalid += not step_info["valid"]
        history.append(action)
        done = terminated or truncated
    env.close()
    steps = len(history)
    return {
        "success": int(env.is_success()), "steps": steps, "sec_per_step": decision_seconds / steps,
        "reflections": reflections, "invalid_actions": invalid, "fallbacks": fallbacks,
        "optimal_steps": optimal, "optimal_from_proposal": optimal_from_proposal,
        "revisions": json.dumps(revisions),
    }


def finished_episodes(path: Path, method: str, dynamics: str) -> set[tuple[int, int]]:
    """(task_seed, config) pairs of `method` × `dynamics` already in the CSV at `path`."""
    if not path.exists() or path.stat().st_size == 0:  # empty: killed before its header reached the disk
        return set()
    with path.open(newline="") as handle:
        reader = csv.DictReader(handle)
        missing = set(COLUMNS) - set(reader.fieldnames or ())
        if missing:
            raise ValueError(f"{path}: not an episode file of this harness; missing columns {sorted(missing)}")
        return {(int(r["task_seed"]), int(r["config"])) for r in reader if r["method"] == method and r["dynamics"] == dynamics}


def evaluate(
    make_agent: Callable[[], Agent],
    method: str,
    dynamics: str,
    task_seeds: Iterable[int],
    n_configs: int,
    out: str | Path,
    env_config: EnvConfig,
    shard: tuple[int, int] = (0, 1),
) -> Path:
    """Run `method` on every (seed, config) not yet in `out`, appending a row per episode.

    `shard = (index, count)` keeps every count-th episode, so that processes of an
    `accelerate launch` split the work; each should write its own `out`.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = finished_episodes(out, method, dynamics)
    episodes = [(s, c) for s in task_seeds for c in range(n_configs)][shard[0]::shard[1]]
    todo = [e for e in episodes if e not in done]
    if not todo:
        return out
    agent = make_agent()
    new_file = not out.exists() or out.stat().st_size == 0
    with out.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS)
        if new_file:
            writer.writeheader()
            handle.flush()
        for seed, config in tqdm(todo, desc=f"eval {method}/{dynamics}"):
            task = generate_task(seed, level=env_config.level, config=config)
            row = run_episode(agent, task, env_config, reset_seed=seed * 10 + config)
            writer.writerow({"method": method, "dynamics": dynamics, "task_seed": seed, "config": config, **row})
            handle.flush()  # an interruption loses at most the episode in flight
    return out
