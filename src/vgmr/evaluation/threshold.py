"""The trigger's threshold, chosen by a stated rule from episode files of the tuning tasks.

The rule (`choose_threshold`): among runs of ours at several `trigger.threshold`s, on the same
tasks as a run that reflects on every step (ours_always_reflect, the same memory setting), keep
those whose success rate is within `margin` (3 points) of that run's, and choose the one with the
lowest reflect rate (reflections over steps, over all episodes); ties go to the higher success,
then to the higher threshold. None qualifies: no threshold is chosen, and the table says why.

`threshold_runs` reads the threshold of each episode file from the run record beside it, so that
the files say what they were run with; `choose_threshold_from_files` is the two together.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from vgmr.evaluation.summary import wilson_interval

MARGIN = 0.03
"""how far below always-reflect's success rate a chosen threshold's may lie (3 points)"""


@dataclass
class ThresholdChoice:
    """The chosen threshold (None when none is within the margin) and the table it was chosen from."""

    threshold: float | None
    table: pd.DataFrame
    """per threshold, and "always" for the run that reflects on every step: episodes, success rate and its
    95 % Wilson interval, reflect rate, seconds per step, and whether it is within the margin"""
    rule: str


def _run_row(name: float | str, episodes: pd.DataFrame) -> dict:
    wins, n = int(episodes["success"].sum()), len(episodes)
    low, high = wilson_interval(wins, n)
    steps = int(episodes["steps"].sum())
    return {"threshold": name, "episodes": n, "success_rate": wins / n, "ci_low": low, "ci_high": high,
            "reflect_rate": int(episodes["reflections"].sum()) / max(steps, 1),
            "sec_per_step": float((episodes["sec_per_step"] * episodes["steps"]).sum() / max(steps, 1))}


def _tasks(episodes: pd.DataFrame) -> set[tuple[int, int]]:
    return set(zip(episodes["task_seed"].astype(int), episodes["config"].astype(int)))


def choose_threshold(runs: Mapping[float, pd.DataFrame], always_reflect: pd.DataFrame,
                     margin: float = MARGIN) -> ThresholdChoice:
    """The lowest reflect rate whose success is within `margin` of `always_reflect`'s (module docstring).
    `runs` maps each threshold to its episodes (rows of an episode file); every run must hold the same
    tasks (seed, configuration) as `always_reflect`, so that the rates compare."""
    if not runs:
        raise ValueError("no runs to choose a threshold from; allowed: one episode file per threshold")
    tasks = _tasks(always_reflect)
    for threshold, episodes in runs.items():
        if _tasks(episodes) != tasks:
            raise ValueError(f"the run at threshold {threshold} holds other tasks than the always-reflect run "
                             f"({len(_tasks(episodes))} against {len(tasks)}); allowed: the same tasks")
    reference = _run_row("always", always_reflect)
    rows = [_run_row(float(t), episodes) for t, episodes in sorted(runs.items())]
    for row in rows:
        row["within_margin"] = row["success_rate"] >= reference["success_rate"] - margin - 1e-12
    reference["within_margin"] = True
    table = pd.DataFrame([*rows, reference])
    eligible = [row for row in rows if row["within_margin"]]
    rule = (f"the lowest reflect rate whose success is within {100 * margin:.0f} points of reflecting on every step "
            f"({100 * reference['success_rate']:.0f} % on {reference['episodes']} episodes)")
    if not eligible:
        return ThresholdChoice(None, table, rule + ": no threshold is within it")
    best = min(eligible, key=lambda row: (row["reflect_rate"], -row["success_rate"], -row["threshold"]))
    return ThresholdChoice(best["threshold"], table, rule)


def threshold_runs(paths: Sequence[str | Path]) -> dict[float, pd.DataFrame]:
    """{trigger.threshold its run record names: the episodes} of each episode file of ours in `paths`."""
    from vgmr.evaluation.experiments import read_episodes
    from vgmr.evaluation.harness import run_records

    runs: dict[float, pd.DataFrame] = {}
    for path in map(Path, paths):
        records = run_records(path)
        if len(records) != 1:
            raise ValueError(f"{path}: {len(records)} run records beside it; allowed: one run of one method")
        (record,) = [entry["record"] for entry in records.values()]
        trigger = record.get("config", {}).get("trigger")
        if not trigger or not record["config"].get("planner", {}).get("use_trigger", False):
            raise ValueError(f"{path}: its run did not use the trigger, so it has no threshold to compare")
        threshold = float(trigger["threshold"])
        if threshold in runs:
            raise ValueError(f"{path}: a second run at threshold {threshold}")
        runs[threshold] = read_episodes(path)
    return runs


def choose_threshold_from_files(paths: Sequence[str | Path], always_reflect: str | Path,
                                margin: float = MARGIN) -> ThresholdChoice:
    """`choose_threshold` of the episode files of ours at `paths` against the always-reflect file."""
    from vgmr.evaluation.experiments import read_episodes

    return choose_threshold(threshold_runs(paths), read_episodes(Path(always_reflect)), margin)
