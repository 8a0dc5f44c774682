"""Per method × dynamics summaries of episode CSVs, with 95 % Wilson intervals, the summary
as a Markdown table beside the paper's numbers (`vgmr summary --markdown`), and paired
comparisons of two runs on the same tasks with the exact McNemar test, and what reflection's
revisions did to each run's progress (`vgmr compare`)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass

import pandas as pd

SUMMARY_COLUMNS = (
    "method", "dynamics", "n_episodes", "success_rate", "ci_low", "ci_high", "sec_per_step", "reflect_rate",
)


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (sensible at 0 % and 100 %)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(episodes: pd.DataFrame) -> pd.DataFrame:
    """One row per (method, dynamics): success rate with its interval, mean seconds per
    step over all steps, and the share of steps on which reflection ran."""
    rows = []
    for (method, dynamics), group in episodes.groupby(["method", "dynamics"], sort=False):
        n, wins = len(group), int(group["success"].sum())
        low, high = wilson_interval(wins, n)
        steps = group["steps"].sum()
        rows.append({
            "method": method, "dynamics": dynamics, "n_episodes": n, "success_rate": wins / n,
            "ci_low": low, "ci_high": high,
            "sec_per_step": float((group["sec_per_step"] * group["steps"]).sum() / steps),
            "reflect_rate": float(group["reflections"].sum() / steps),
        })
    return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))


def mcnemar_exact(only_first: int, only_second: int) -> float:
    """Two-sided exact McNemar p: the chance, with each discordant task equally likely to go
    either way, of a split at least as uneven as `only_first` : `only_second`."""
    n, fewer = only_first + only_second, min(only_first, only_second)
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(math.comb(n, k) for k in range(fewer + 1)) / 2 ** n)


@dataclass(frozen=True)
class PairedComparison:
    """Two runs on the tasks they share: who solved what, and the exact McNemar p."""

    n_tasks: int
    both: int
    only_first: int
    only_second: int
    neither: int

    @property
    def p_value(self) -> float:
        return mcnemar_exact(self.only_first, self.only_second)

    def describe(self, first: str, second: str) -> str:
        rates = [(self.both + only) / self.n_tasks for only in (self.only_first, self.only_second)]
        return (f"{self.n_tasks} shared episodes: {first} {rates[0]:.0%}, {second} {rates[1]:.0%} "
                f"({100 * (rates[0] - rates[1]):+.0f} points); only {first} solves {self.only_first}, only "
                f"{second} {self.only_second}, both {self.both}, neither {self.neither}; "
                f"exact McNemar p = {self.p_value:.2g}")


EPISODE_KEY = ["task_seed", "config"]


def shared_episodes(first: pd.DataFrame, second: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The episodes of two runs on the (task_seed, config) both ran, in the same order; each run's
    episodes must be there once."""
    for name, episodes in (("first", first), ("second", second)):
        repeated = episodes.duplicated(EPISODE_KEY)
        if repeated.any():
            raise ValueError(f"the {name} run has episodes {episodes.loc[repeated, EPISODE_KEY].values.tolist()} "
                             "twice; allowed: each (task_seed, config) once")
    keys = first[EPISODE_KEY].merge(second[EPISODE_KEY], on=EPISODE_KEY)
    if keys.empty:
        raise ValueError("the two runs share no (task_seed, config) episode; allowed: runs on the same tasks")
    return keys.merge(first, on=EPISODE_KEY), keys.merge(second, on=EPISODE_KEY)


def paired_comparison(first: pd.DataFrame, second: pd.DataFrame) -> PairedComparison:
    """Pair the episodes of two runs by (task_seed, config); tasks only one run has are left out."""
    return counted_pairs(*shared_episodes(first, second))


def counted_pairs(first: pd.DataFrame, second: pd.DataFrame) -> PairedComparison:
    """Who solved what, of two runs' episodes already paired row by row (`shared_episodes`)."""
    a, b = first["success"].astype(bool), second["success"].astype(bool)
    return PairedComparison(len(first), int((a & b).sum()), int((a & ~b).sum()), int((~a & b).sum()),
                            int((~a & ~b).sum()))


@dataclass(frozen=True)
class RevisionCounts:
    """The steps at which reflection replaced the proposal, by what the swap did to the step's progress
    (an optimal action brings the goal one step closer): the closed-loop counterpart of `vgmr validate`'s
    fixed and broken."""

    steps: int
    """every step of the episodes, reflecting or not"""
    fixed: int
    """the proposal was not optimal, the action taken is"""
    broken: int
    """the proposal was optimal, the action taken is not"""
    neither: int
    """both optimal (several actions can be) or both not"""
    gained: int
    """the steps toward the goal the actions taken made beyond what the proposals would have made (a step's
    advantage is +1, 0 for a refused action, -1 for one that moves away): a break to a move away costs two"""

    def describe(self, label: str) -> str:
        per_100 = 100 / self.steps
        revised = self.fixed + self.broken + self.neither
        return (f"{label}: reflection replaced the proposal at {revised * per_100:.1f} of 100 steps: fixed "
                f"{self.fixed * per_100:.1f}, broke {self.broken * per_100:.1f}, neither {self.neither * per_100:.1f}; "
                f"{self.gained * per_100:+.1f} steps toward the goal against the proposals'")


def revision_counts(episodes: pd.DataFrame) -> RevisionCounts:
    """What reflection's revisions did over `episodes` (their `revisions` column, as the harness writes it)."""
    fixed = broken = neither = gained = 0
    for text in episodes["revisions"]:
        for revision in json.loads(text):
            proposed, final = revision["advantage_proposed"], revision["advantage_final"]
            fixed += final == 1 and proposed != 1
            broken += proposed == 1 and final != 1
            neither += (proposed == 1) == (final == 1)
            gained += final - proposed
    return RevisionCounts(int(episodes["steps"].sum()), fixed, broken, neither, gained)


@dataclass(frozen=True)
class PaperNumbers:
    """The paper's numbers that a summary row is set beside."""

    success: Mapping[tuple[str, str], float]
    """success rate in % per (method, dynamics): Fig. 3 and Fig. 4b"""
    seconds: Mapping[str, float]
    """seconds per step per method: Fig. 4a, measured with diffusion dynamics on a GPU"""


def markdown_table(summary: pd.DataFrame, paper: PaperNumbers) -> str:
    """`summary` (the columns of `SUMMARY_COLUMNS`) as a Markdown table, each row beside the
    paper's success rate and seconds per step; "—" where the paper gives none. The paper's
    seconds stand beside rows with diffusion dynamics or none, as Fig. 4a measured them."""
    def cell(value: float | None, form: str) -> str:
        return "—" if value is None else format(value, form)

    lines = ["| method | dynamics | episodes | success % (95 % CI) | paper % "
             "| s / step | paper s / step | reflect rate |",
             "|---|---|---|---|---|---|---|---|"]
    for row in summary.itertuples(index=False):
        seconds = paper.seconds.get(row.method) if row.dynamics in ("diffusion", "none") else None
        lines.append(
            f"| {row.method} | {row.dynamics} | {row.n_episodes} | {100 * row.success_rate:.0f} "
            f"({100 * row.ci_low:.0f}-{100 * row.ci_high:.0f}) "
            f"| {cell(paper.success.get((row.method, row.dynamics)), '.1f')} "
            f"| {row.sec_per_step:.3f} | {cell(seconds, '.1f')} | {row.reflect_rate:.2f} |")
    return "\n".join(lines)
