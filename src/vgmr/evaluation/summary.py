"""Per method × dynamics summaries of episode CSVs, with 95 % Wilson intervals."""

from __future__ import annotations

import math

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
