"""Per method × dynamics summaries of episode CSVs, with 95 % Wilson intervals, and the
summary as a Markdown table beside the paper's numbers (`vgmr summary --markdown`)."""

from __future__ import annotations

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
