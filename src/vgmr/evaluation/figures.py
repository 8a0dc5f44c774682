"""The paper's figures from episode CSVs and summaries: matplotlib, PNG + PDF, 95 % intervals.

No backend is chosen here: a Jupyter kernel keeps its inline one, so that a notebook shows
every figure it saves, and elsewhere matplotlib falls back to Agg when there is no display.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from vgmr.evaluation.experiments import PAPER_SECONDS, PAPER_SUCCESS
from vgmr.evaluation.summary import wilson_interval
from vgmr.progress import in_jupyter


def save(figure: plt.Figure, stem: str | Path) -> list[Path]:
    """Write `stem`.png and `stem`.pdf, show the figure in a Jupyter notebook (its cell's
    output holds the image), then close it; the paths."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    for path in paths:
        figure.savefig(path, bbox_inches="tight", dpi=150)
    if in_jupyter():
        from IPython.display import display

        display(figure)  # closed next, so the inline backend does not show it a second time
    plt.close(figure)
    return paths


def _label(method: str, dynamics: str) -> str:
    """A tick label that fits under its bar: two words of the method's name a line (long names
    written on one line ran into their neighbours), then the dynamics."""
    words = method.replace("_", " ").split()
    lines = [" ".join(words[i:i + 2]) for i in range(0, len(words), 2)]
    return "\n".join(lines if dynamics == "none" else [*lines, f"({dynamics})"])


def _episodes_note(counts) -> str:
    """What a figure's intervals and bars rest on, for its caption line."""
    low, high = int(min(counts)), int(max(counts))
    episodes = f"{low}" if low == high else f"{low}-{high}"
    return f"{episodes} episodes per bar; error bars: 95 % Wilson interval"


def success_bars(summary: pd.DataFrame, title: str, paper: dict = PAPER_SUCCESS) -> plt.Figure:
    """Success rate per (method, dynamics) with 95 % intervals; the paper's number as a marker."""
    figure, axis = plt.subplots(figsize=(max(4, 0.9 * len(summary) + 1), 3.2))
    x = np.arange(len(summary))
    rate = 100 * summary["success_rate"].to_numpy()
    errors = 100 * np.stack([summary["success_rate"] - summary["ci_low"], summary["ci_high"] - summary["success_rate"]])
    axis.bar(x, rate, yerr=errors, capsize=3, color="tab:blue", label="measured (95 % CI)")
    marks = [paper.get((m, d), np.nan) for m, d in zip(summary["method"], summary["dynamics"])]
    axis.scatter(x, marks, marker="_", s=300, color="tab:red", zorder=3, label="paper")
    axis.set_xticks(x, [_label(m, d) for m, d in zip(summary["method"], summary["dynamics"])], fontsize=7)
    axis.set_ylabel("success rate (%)")
    axis.set_ylim(0, 100)
    axis.set_title(f"{title}\n{_episodes_note(summary['n_episodes'])}", fontsize=9)
    axis.legend(fontsize=7)
    return figure


REFERENCE = "reflectvlm"
"""the method whose time per step Fig. 4a's ratios divide by"""


def step_time_ratios(summary: pd.DataFrame, paper: dict = PAPER_SECONDS) -> pd.DataFrame:
    """Each imagining method's seconds per step over ReflectVLM's at the same dynamics, from
    `summary`, beside the paper's ratio (NaN where the paper gives none, or for sim dynamics:
    the paper timed diffusion); MCTS and methods without dynamics are left out."""
    rows = []
    for row in summary.itertuples(index=False):
        reference = summary[(summary["method"] == REFERENCE) & (summary["dynamics"] == row.dynamics)]
        if row.dynamics == "none" or reference.empty:
            continue
        paper_ratio = paper.get(row.method, np.nan) / paper[REFERENCE] if row.dynamics == "diffusion" else np.nan
        rows.append({"method": row.method, "dynamics": row.dynamics,
                     "ratio": row.sec_per_step / float(reference["sec_per_step"].iloc[0]), "paper_ratio": paper_ratio})
    return pd.DataFrame(rows, columns=["method", "dynamics", "ratio", "paper_ratio"])


def seconds_bars(summary: pd.DataFrame, paper: dict = PAPER_SECONDS) -> plt.Figure:
    """Fig. 4a: seconds per step of every method on a log axis (MCTS takes 10-100x the others,
    which a linear axis flattens), measured on a CPU beside the paper's GPU numbers; and, in a
    panel of their own, the times per step as ratios to ReflectVLM's, beside the paper's ratios."""
    figure, axes = plt.subplots(1, 2, figsize=(8, 3.2), layout="constrained")
    x, width = np.arange(len(summary)), 0.4
    axes[0].bar(x - width / 2, summary["sec_per_step"], width, color="tab:blue", label="measured (CPU)")
    papers = [paper.get(m, np.nan) if d in ("diffusion", "none") else np.nan
              for m, d in zip(summary["method"], summary["dynamics"])]
    axes[0].bar(x + width / 2, papers, width, color="tab:gray", label="paper (GPU)")
    axes[0].set_xticks(x, [_label(m, d) for m, d in zip(summary["method"], summary["dynamics"])], fontsize=7)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("seconds per step (log)")
    axes[0].set_title(f"mean over {int(summary['n_episodes'].min())}+ episodes", fontsize=9)
    axes[0].legend(fontsize=7)
    ratios = step_time_ratios(summary, paper)
    x = np.arange(len(ratios))
    axes[1].bar(x - width / 2, ratios["ratio"], width, color="tab:blue", label="measured")
    axes[1].bar(x + width / 2, ratios["paper_ratio"], width, color="tab:gray", label="paper")
    axes[1].axhline(1.0, color="black", linewidth=0.8)
    axes[1].set_xticks(x, [_label(m, d) for m, d in zip(ratios["method"], ratios["dynamics"])], fontsize=7)
    axes[1].set_ylabel(f"time per step / {REFERENCE}'s")
    axes[1].set_title("ratio to ReflectVLM" if len(ratios) else "no ReflectVLM run to divide by", fontsize=9)
    axes[1].legend(fontsize=7)
    return figure


def revision_advantages(episodes: pd.DataFrame) -> np.ndarray:
    """True one-step advantages of the proposals that reflection revised."""
    values = [r["advantage_proposed"] for text in episodes["revisions"] for r in json.loads(text)]
    return np.asarray(values, dtype=float)


PAPER_REVISED_ADVANTAGE_MEAN = 0.52
"""Fig. 4c of the paper: the mean advantage of the proposals that ours revised"""


def revision_table(runs: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Per method of `runs` ({name: episodes}): its episodes, steps and revised steps, their
    share of the steps, and the mean true advantage of the proposals revised (NaN: none)."""
    rows = []
    for name, episodes in runs.items():
        values, steps = revision_advantages(episodes), int(episodes["steps"].sum())
        rows.append({"method": name, "episodes": len(episodes), "steps": steps, "revised": len(values),
                     "revised_share": len(values) / max(steps, 1),
                     "mean_advantage": values.mean() if len(values) else float("nan")})
    return pd.DataFrame(rows, columns=["method", "episodes", "steps", "revised", "revised_share", "mean_advantage"])


def advantage_histogram(runs: dict[str, pd.DataFrame]) -> plt.Figure:
    """Fig. 4c: advantage of revised actions per method, with its mean and the share of steps
    revised; the paper's mean for ours as a line (it reports ReflectVLM's histogram as flat)."""
    # constrained layout makes room for the legend below the axes, where it covers no bar
    figure, axis = plt.subplots(figsize=(4.5, 3.6), layout="constrained")
    bins = np.arange(-3.5, 2.5, 1.0)
    for row in revision_table(runs).itertuples(index=False):
        label = f"{row.method}: mean {row.mean_advantage:.2f}, {100 * row.revised_share:.1f} % of steps revised"
        axis.hist(revision_advantages(runs[row.method]), bins=bins, alpha=0.5, label=label)
    axis.axvline(PAPER_REVISED_ADVANTAGE_MEAN, color="tab:red", linestyle="--",
                 label=f"paper, ours: mean {PAPER_REVISED_ADVANTAGE_MEAN:.2f}")
    axis.set_xlabel("true advantage of the revised proposal (Δd, one step)")
    axis.set_ylabel("revised steps")
    axis.set_title(" / ".join(f"{name}: {len(episodes)} episodes" for name, episodes in runs.items()), fontsize=8)
    figure.legend(fontsize=7, loc="outside lower center")
    return figure


PAPER_OPTIMAL_FROM_PROPOSAL = 0.789
"""Fig. 2b of the paper: the share of optimal actions that the proposal stage produces"""
PAPER_REFLECTION_GAIN = 18.0
"""Fig. 2b of the paper: success points that reflection adds over the proposal alone"""


def early_exit(episodes: pd.DataFrame, proposal_only: pd.DataFrame) -> tuple[dict, plt.Figure]:
    """Fig. 2b: share of optimal actions given by the proposal, and success with and without
    reflection, each beside the paper's value (the paper gives the gain, not the two rates)."""
    optimal = int(episodes["optimal_steps"].sum())
    share = episodes["optimal_from_proposal"].sum() / max(optimal, 1)
    rates = {"proposal only": proposal_only["success"].mean(), "with reflection": episodes["success"].mean()}
    intervals = {k: wilson_interval(int(round(v * n)), n) for (k, v), n in
                 zip(rates.items(), (len(proposal_only), len(episodes)))}
    # constrained layout keeps the pie's labels clear of the bars
    figure, axes = plt.subplots(1, 2, figsize=(7.5, 3), layout="constrained")
    axes[0].pie([share, 1 - share], labels=["proposal", "reflection"], autopct="%.1f%%")
    paper_share = f"{100 * PAPER_OPTIMAL_FROM_PROPOSAL:.1f} %"
    axes[0].set_title(f"optimal actions produced at\n(paper: {paper_share} at the proposal)", fontsize=9)
    names = list(rates)
    values = [100 * rates[k] for k in names]
    errors = [[100 * (rates[k] - intervals[k][0]) for k in names], [100 * (intervals[k][1] - rates[k]) for k in names]]
    axes[1].bar(names, values, yerr=errors, capsize=3)
    axes[1].set_ylabel("success rate (%)")
    axes[1].set_ylim(0, 100)
    gain = values[1] - values[0]
    axes[1].set_title(f"reflection adds {gain:+.0f} points (paper: +{PAPER_REFLECTION_GAIN:.0f})\n"
                      f"{len(proposal_only)} and {len(episodes)} episodes; 95 % Wilson interval", fontsize=9)
    stats = {"optimal_share_from_proposal": float(share), **{f"success_{k}": float(v) for k, v in rates.items()}}
    return stats, figure


def observation_figure(goal_image: np.ndarray, image: np.ndarray) -> plt.Figure:
    """The goal and the current image side by side."""
    figure, axes = plt.subplots(1, 2, figsize=(5, 2.5))
    for axis, (name, picture) in zip(axes, [("goal", goal_image), ("current", image)]):
        axis.imshow(picture)
        axis.set_title(name)
        axis.axis("off")
    return figure


def imagined_paths_figure(explanation) -> plt.Figure:
    """One row per imagined path (`StepExplanation.paths`): its frames under its actions, and its Δd."""
    paths, horizon = explanation.paths, max(len(p.actions) for p in explanation.paths)
    figure, axes = plt.subplots(len(paths), horizon, figsize=(1.6 * horizon, 1.7 * len(paths)), squeeze=False)
    for row, (path, advantage) in enumerate(zip(paths, explanation.advantages)):
        for col, axis in enumerate(axes[row]):
            axis.axis("off")
            if col < len(path.actions):
                axis.imshow(path.images[col])
                axis.set_title(path.actions[col], fontsize=6)
        axes[row, 0].text(-0.1, 0.5, f"path {row}\nΔd={advantage:.2f}", transform=axes[row, 0].transAxes,
                          ha="right", fontsize=7)
    return figure


def first_token_figure(explanation) -> plt.Figure:
    """The first answer token's distribution under each reflect context and after aggregation."""
    figure, axis = plt.subplots(figsize=(5, 2.5))
    for k, (probs, advantage) in enumerate(zip(explanation.path_probs, explanation.advantages)):
        axis.plot(explanation.tokens, probs, "o--", alpha=0.5, label=f"path {k} (Δd={advantage:.1f})")
    axis.plot(explanation.tokens, explanation.aggregated, "k-o", label="aggregated")
    axis.legend(fontsize=6)
    axis.set_ylabel("p(first answer token)")
    return figure


def trigger_diagnostics_figure(runs: dict[str, dict]) -> plt.Figure:
    """Beside Fig. 2b: the trigger on the policy's closed-loop states, one line per trigger of `runs`
    ({name: `vgmr.evaluation.trigger_diagnostics.trigger_closed_loop`'s result}), against the label
    "optimal". Left: reliability (mean confidence per bin against the share of optimal proposals in it).
    Right: per threshold, the reflect rate and the share of the non-optimal proposals sent to reflection.
    Rates with 95 % Wilson intervals; each trigger's own threshold dotted."""
    # constrained layout makes room for the legends below the axes, where they cover no point
    figure, axes = plt.subplots(1, 2, figsize=(9, 4.2), layout="constrained")
    axes[0].plot([0, 1], [0, 1], color="gray", linewidth=0.8, linestyle=":", label="calibrated")
    for (name, metrics), color in zip(runs.items(), plt.rcParams["axes.prop_cycle"].by_key()["color"]):
        m = metrics["optimal"]
        bins = m["reliability"]
        x = [b["mean_confidence"] for b in bins]
        y = np.array([b["observed_rate"] for b in bins])
        errors = np.abs(np.array([[b["observed_ci_low"] for b in bins], [b["observed_ci_high"] for b in bins]]) - y)
        axes[0].errorbar(x, y, yerr=errors, marker="o", capsize=2, color=color,
                         label=f"{name}: AUROC {m['auroc']:.2f}, BCE {m['bce']:.2f} ({m['bce_constant']:.2f} constant)")
        rows = m["thresholds"]
        t = [r["threshold"] for r in rows]
        for key, style, what in (("reflect", "-", "reflect rate"),
                                 ("negatives_reflected", "--", "non-optimal reflected")):
            rate = [100 * r[key]["rate"] for r in rows]
            axes[1].plot(t, rate, style, color=color, label=f"{name}: {what}")
            axes[1].fill_between(t, [100 * r[key]["ci_low"] for r in rows], [100 * r[key]["ci_high"] for r in rows],
                                 color=color, alpha=0.15, linewidth=0)
        axes[1].axvline(metrics["threshold"], color=color, linestyle=":", linewidth=0.8)
    base = next(iter(runs.values()))["optimal"]
    axes[0].set_xlim(0, 1)
    axes[0].set_ylim(0, 1)
    axes[0].set_xlabel("trigger confidence (bin mean)")
    axes[0].set_ylabel("share of proposals optimal")
    axes[0].set_title(f"reliability on {base['n']} closed-loop states\n(base rate {base['base_rate']:.2f}; "
                      "95 % Wilson interval)", fontsize=9)
    axes[0].legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.18))
    axes[1].set_xlabel("threshold (exit early at confidence >= it)")
    axes[1].set_ylabel("% of states / of non-optimal proposals")
    axes[1].set_ylim(0, 100)
    axes[1].set_title("reflect rate and non-optimal proposals sent to reflection\n(bands: 95 % Wilson interval; "
                      "dotted: the configured threshold)", fontsize=9)
    axes[1].legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.18))
    return figure
