"""Closed-loop evaluation: an agent on task seeds × initial configurations, one CSV row an episode.

Each row: method, dynamics, task_seed, config, success, steps, sec_per_step (the
agent's decision time, as in the paper's Fig. 4a), reflections, invalid actions,
fallbacks (steps where the agent's output was malformed and it fell back),
optimal steps (the action brought the goal one step closer) and how many of them
the proposal already gave (Fig. 2b), and `revisions`:
JSON of every step where reflection changed the proposal, with the true one-step
advantage d(s) - d(s') of the proposed and of the final action from the simulator.
The CSV is appended episode by episode, each row whole and on the disk before the next episode
(`episode_files`), so an interrupted run loses at most the episode in flight; finished episodes
are skipped on restart, and each (seed, configuration) is run once: a seed listed twice is an error.

Beside it, `<out>.run.json` keeps per method × dynamics the record of what its episodes
depend on (config sections, checkpoint fingerprints: `agents.catalogue.agent_record`) with
the git revision; a run that would append episodes of a different record stops instead,
so that one file never mixes two configurations, and so does one with no episode left to
run, so that a file's episodes are never taken for those of other models.
"""

from __future__ import annotations

import collections
import ctypes
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from vgmr.agents.base import Agent
from vgmr.config import EnvConfig, with_added_fields
from vgmr.env import ActionParseError, AssemblyEnv, Expert, State, Task, generate_task, parse_action
from vgmr.env.rules import transition
from vgmr.errors import read_json
from vgmr.evaluation.episode_files import appending, episode_keys, merge_parts, part_path
from vgmr.models.common import seeded
from vgmr.progress import tqdm
from vgmr.provenance import stamp, write_json_atomic
from vgmr.typed import typed


def one_step_advantage(task: Task, expert: Expert, state: State, action: str) -> int:
    """d(s) - d(s') for `action` at ε = 0; an invalid or malformed action leaves s' = s (0)."""
    try:
        nxt, _ = transition(task, state, parse_action(action, task.colors))
    except ActionParseError:
        return 0
    return expert.distance(state) - expert.distance(nxt)


def run_episode(agent: Agent, task: Task, env_config: EnvConfig, reset_seed: int = 0) -> dict[str, Any]:
    """One episode of at most `env_config.max_steps` steps; the row's measured fields.

    The episode draws torch's random numbers (the diffusion dynamics' noise) from `reset_seed`,
    so that it plays the same whichever episodes ran before it in the process: a resumed or
    split evaluation gives the episodes of an uninterrupted one."""
    with seeded(reset_seed):
        return _run_episode(agent, task, env_config, reset_seed)


def _run_episode(agent: Agent, task: Task, env_config: EnvConfig, reset_seed: int) -> dict[str, Any]:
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
    return {(s, c) for m, d, s, c in episode_keys(path) if (m, d) == (method, dynamics)}


def record_path(out: Path) -> Path:
    """The file beside the episode file `out` that keeps its runs' records."""
    return out.with_name(f"{out.stem}.run.json")


def run_records(out: Path) -> dict[str, Any]:
    """The run records kept beside the episode file `out` ({} when it has none yet)."""
    path = record_path(out)
    remedy = f"it records what {out}'s episodes were run with: restore it, or move both files aside and run again"
    return read_json(path, remedy) if path.exists() else {}


def checked_records(out: Path, method: str, dynamics: str, record: dict[str, Any],
                    has_episodes: bool) -> dict[str, Any] | None:
    """`out`'s run records with `record` added for its `method` × `dynamics` episodes
    (`has_episodes`: it already holds some), or None when they hold it already; stops when
    those episodes were run with another record (naming the fields that differ)."""
    path, key = record_path(out), f"{method}/{dynamics}"
    records = run_records(out)
    if key in records:
        changed = record_changes(as_now(records[key]["record"]), record)
        if changed:
            raise ValueError(f"{out}: its {key} episodes were run with other models or config ({'; '.join(changed)}); "
                             f"move {out} aside or pass another output file")
        return None
    if has_episodes:
        raise ValueError(f"{out}: its {key} episodes have no record in {path}, so the configuration they were run "
                         f"with is unknown; move {out} aside or pass another output file")
    return {**records, key: {"record": record, **stamp()}}


def as_now(record: dict[str, Any]) -> dict[str, Any]:
    """A kept run record with its config in today's terms (`with_added_fields`), to compare with a new one."""
    return {**record, "config": with_added_fields(record["config"])} if "config" in record else record


def record_changes(old: Any, new: Any, prefix: str = "") -> list[str]:
    """'field: old -> new' for every leaf of the `new` run record that `old` holds otherwise. Fields
    only `old` holds are left out: the method no longer reads them (they left its record, or the
    configuration), so they cannot set its episodes apart."""
    if isinstance(new, dict):
        old = old if isinstance(old, dict) else {}
        return [line for name in sorted(new) for line in record_changes(old.get(name), new[name], f"{prefix}{name}.")]
    return [] if old == new else [f"{prefix.rstrip('.')}: {old!r} -> {new!r}"]


def evaluate(
    make_agent: Callable[[], Agent],
    method: str,
    dynamics: str,
    task_seeds: Iterable[int],
    n_configs: int,
    out: str | Path,
    env_config: EnvConfig,
    shard: tuple[int, int] = (0, 1),
    processes: int = 1,
    make_record: Callable[[], dict[str, Any]] | None = None,
) -> Path:
    """Run `method` on every (seed, config) not yet in `out`, appending a row per episode.

    `make_record()` (what the episodes depend on) is checked against `out`'s before the
    agent is built (`checked_records`) and kept once it is; None checks nothing. With no
    episode left to run it is still checked, so that episodes of other models or another
    config are never taken for those of the models loaded now, and nothing is written (a
    read-only results folder that is up to date is fine).

    `shard = (index, count)` with count > 1 keeps every count-th episode not in `out` and
    appends it to `part_path(out, index)`, so that processes of an `accelerate launch`
    split the work; `merge_parts` joins them. `processes` > 1 does that here, with spawned
    processes of one thread each (on a CPU, one core an evaluation: the condition the
    default run's seconds per step were measured in) that end when this process does.
    `make_agent` must then pickle (a `functools.partial` of a module-level function, not a lambda).
    """
    task_seeds = check_episodes(list(task_seeds), n_configs)
    processes = typed("processes", processes, int)
    if processes < 1:
        raise ValueError(f"processes={processes}; allowed: >= 1")
    out = Path(out)
    if processes > 1:
        return _evaluate_in_processes(make_agent, method, dynamics, task_seeds, n_configs, out, env_config,
                                      processes, make_record)
    index, count = shard
    if count == 1:
        merge_parts(out)  # what an interrupted split evaluation left
    target = out if count == 1 else part_path(out, index)
    in_out = finished_episodes(out, method, dynamics)
    done = in_out if target == out else in_out | finished_episodes(target, method, dynamics)
    episodes = [(s, c) for s in task_seeds for c in range(n_configs)][index::count]
    todo = [e for e in episodes if e not in done]
    records = None if make_record is None else checked_records(out, method, dynamics, make_record(),
                                                                 has_episodes=bool(in_out))
    if not todo:
        return target
    agent = make_agent()
    if records is not None:  # only now, so that an agent that cannot be built (no endpoint) leaves no record
        write_json_atomic(record_path(out), records)
    with appending(target) as write:
        desc = f"eval {method}/{dynamics}" + (f" {index + 1}/{count}" if count > 1 else "")
        for seed, config in tqdm(todo, desc=desc):
            task = generate_task(seed, level=env_config.level, config=config)
            row = run_episode(agent, task, env_config, reset_seed=seed * 10 + config)
            write({"method": method, "dynamics": dynamics, "task_seed": seed, "config": config, **row})
    return target


def check_episodes(task_seeds: list[int], n_configs: int) -> list[int]:
    """The seeds as integers, after checking that they are some, each once, and that `n_configs` >= 1:
    a seed listed twice would run (and write) its episodes twice."""
    seeds = [typed("task seed", seed, int) for seed in task_seeds]
    if not seeds:
        raise ValueError("no task seeds to evaluate; allowed: at least one seed")
    repeated = sorted(seed for seed, times in collections.Counter(seeds).items() if times > 1)
    if repeated:
        raise ValueError(f"task seeds {', '.join(map(str, repeated))} are listed more than once; allowed: each "
                         "seed once")
    if typed("n_configs", n_configs, int) < 1:
        raise ValueError(f"n_configs={n_configs}; allowed: >= 1 initial configuration per task")
    return seeds


def _evaluate_in_processes(make_agent: Callable[[], Agent], method: str, dynamics: str, task_seeds: list[int],
                           n_configs: int, out: Path, env_config: EnvConfig, processes: int,
                           make_record: Callable[[], dict[str, Any]] | None) -> Path:
    """`evaluate` split over `processes` spawned single-threaded processes, then merged into `out`."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    merge_parts(out)
    with ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn"),
                             initializer=start_worker, initargs=(os.getpid(),)) as pool:
        jobs = [pool.submit(evaluate, make_agent, method, dynamics, task_seeds, n_configs, out, env_config,
                            shard=(index, processes), make_record=make_record) for index in range(processes)]
        for job in jobs:
            job.result()  # a failed process raises its error here
    return merge_parts(out)


PR_SET_PDEATHSIG = 1
"""prctl(2) option: the signal a process gets when its parent dies (Linux)"""


def start_worker(parent: int) -> None:
    """Initialiser of an evaluation process: one torch thread, and an end when `parent` ends.

    Linux sends SIGKILL on the parent's death (`PR_SET_PDEATHSIG`); a thread that watches
    the parent's pid covers other systems and a parent that died before the call took effect.
    Rows are whole on the disk before each next episode, so a worker killed anywhere loses
    only its episode in flight.
    """
    import torch

    torch.set_num_threads(1)
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    threading.Thread(target=_end_with, args=(parent,), daemon=True).start()


def _end_with(parent: int, every: float = 1.0) -> None:
    """Exit this process once `parent` is no longer its parent (an orphan's parent becomes another process)."""
    while os.getppid() == parent:
        time.sleep(every)
    os._exit(1)
