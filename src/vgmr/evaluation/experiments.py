"""The paper's experiments as method runs: episodes per (method, dynamics) and their summary.

Episodes go to `results/<scale>/episodes/<method>_<dynamics>.csv` (resumable, see
`harness`); `results/<scale>/summary.csv` has one row per method x dynamics, and
`summary.json` beside it, per method x dynamics, the seeds, configurations and digest of
its episodes, the record they were run with (config sections and checkpoint fingerprints,
from the episode file's `.run.json`) and the git revision that first summarised them.
"""

from __future__ import annotations

import hashlib
import io
import sys
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import pandas as pd

from vgmr.agents.catalogue import DYNAMICS, METHODS, agent_record, build_agent
from vgmr.errors import InputError, read_json, writing
from vgmr.evaluation.episode_files import COLUMNS, has_no_episodes, whole_rows
from vgmr.evaluation.harness import evaluate, run_records
from vgmr.evaluation.status import file_status
from vgmr.evaluation.summary import SUMMARY_COLUMNS, PaperNumbers, markdown_table, summarize
from vgmr.provenance import stamp, write_record_if_changed
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import Pipeline
from vgmr.typed import typed

# The paper's numbers (%, Fig. 3 success; Fig. 4a seconds per step; Fig. 4b success).
PAPER_SUCCESS = {
    ("zero_shot", "none"): 15.0, ("mcts", "none"): 24.0, ("bc", "none"): 47.8,
    ("reflectvlm", "diffusion"): 56.6, ("reflectvlm", "sim"): 61.2,
    ("ours", "diffusion"): 81.2, ("ours", "sim"): 82.8,
    ("ours_oracle", "diffusion"): 83.2, ("ours_oracle", "sim"): 84.8,
    ("ours_single_path", "diffusion"): 79.4, ("ours_best_of_n", "diffusion"): 75.4,
    ("ours_majority", "diffusion"): 73.8, ("ours_w1", "diffusion"): 80.0,
}
PAPER_SECONDS = {"mcts": 391.4, "reflectvlm": 19.6, "ours": 10.8, "ours_always_reflect": 19.1}
PAPER = PaperNumbers(PAPER_SUCCESS, PAPER_SECONDS)


def episodes_path(pipeline: Pipeline, method: str, dynamics: str) -> Path:
    return pipeline.root / "episodes" / f"{method}_{dynamics}.csv"


def eval_seeds(eval_tasks: int, split: str = "eval") -> list[int]:
    """The first `eval_tasks` seeds of `seeds/<split>.txt`: a figure notebook's task list, its
    parameter checked (a slice would take -1 as "all but the last" and 0 as none)."""
    seeds = load_seeds(split)
    count = typed("eval_tasks", eval_tasks, int)
    if not 1 <= count <= len(seeds):
        raise ValueError(f"eval_tasks={eval_tasks!r}; allowed: 1 to {len(seeds)}, the seeds in seeds/{split}.txt")
    return seeds[:count]


def method_runs(methods: str, dynamics: str) -> list[tuple[str, str]]:
    """(method, dynamics) of a notebook's comma-separated `methods` and `dynamics`: each method
    that imagines once per dynamics, the others with "none"; an unknown name lists the allowed ones."""
    names = [name.strip() for name in typed("methods", methods, str).split(",") if name.strip()]
    variants = [name.strip() for name in typed("dynamics", dynamics, str).split(",") if name.strip()]
    runs = [(m, d) for m in names for d in (variants if m in METHODS and METHODS[m].imagines else ["none"])]
    if not runs:
        raise ValueError(f"methods={methods!r} names no method; allowed: {', '.join(METHODS)}")
    check_runs(runs)
    return runs


def check_runs(runs: Sequence[tuple[str, str]]) -> None:
    """Every (method, dynamics) names a method of `METHODS` and, where it imagines, one of `DYNAMICS`."""
    for method, dynamics in runs:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
        if METHODS[method].imagines and dynamics not in DYNAMICS:
            raise ValueError(f"dynamics {dynamics!r} for {method}; allowed: {', '.join(DYNAMICS)}")


def run_methods(pipeline: Pipeline, runs: Sequence[tuple[str, str]], seeds: Sequence[int], n_configs: int,
                skip_unavailable: bool = True, run_missing: bool = True, processes: int = 1) -> pd.DataFrame:
    """Evaluate every (method, dynamics) in `runs` on `seeds` x configurations; their summary.

    Methods that do not imagine take dynamics "none". An unavailable method (the
    zero-shot endpoint unset) is reported and skipped when `skip_unavailable`.
    `run_missing=False` evaluates nothing: it summarises the episodes already run
    (`make figures`), with a warning for each file whose run record is not the one its method
    would run with now, and a method with none is reported and left out. `processes`
    splits each method's episodes over that many single-threaded CPU processes.
    The summary returned covers exactly the episodes asked for, so that a figure on
    fewer tasks compares like with like; `summary.csv` covers every episode each
    file holds (see `record_summary`).
    """
    from vgmr.agents.zero_shot import Unavailable

    check_runs(runs)
    run_missing = typed("run_missing", run_missing, bool)  # a notebook parameter: "False" must not run
    skip_unavailable = typed("skip_unavailable", skip_unavailable, bool)
    paths = []
    for method, dynamics in runs:
        dynamics = dynamics if METHODS[method].imagines else "none"
        out = episodes_path(pipeline, method, dynamics)
        if not run_missing:
            if out.exists():
                _warn_if_stale(pipeline, out)
                paths.append(out)
            else:
                print(f"skipped {method}/{dynamics}: no episodes in {out} yet")
            continue
        try:
            agent = (method, dynamics, pipeline.store)
            evaluate(partial(build_agent, *agent, seed=pipeline.config.seed), method, dynamics, seeds, n_configs, out,
                     pipeline.config.env, processes=processes,
                     make_record=partial(agent_record, *agent, seed=pipeline.config.seed))
        except Unavailable as error:
            if not skip_unavailable:
                raise
            print(f"skipped {method}: {error}")
            continue
        paths.append(out)
    if not paths:
        return pd.DataFrame(columns=list(SUMMARY_COLUMNS))
    episodes = _read_episodes(paths)
    record_summary(pipeline, episodes)
    return summarize(asked_episodes(episodes, seeds, n_configs))


def _warn_if_stale(pipeline: Pipeline, out: Path) -> None:
    """Say on stderr that the episodes of `out` are plotted although they were run with other models or
    config than the ones loaded now (`status.file_status`)."""
    status = file_status(pipeline.store, out)
    if status != "current":
        print(f"warning: {out} is {status}; its episodes are plotted as they are", file=sys.stderr, flush=True)


def _read_episodes(paths: Sequence[Path]) -> pd.DataFrame:
    frames = [read_episodes(p) for p in paths if not has_no_episodes(p)]
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=list(COLUMNS))


def read_episodes(path: Path) -> pd.DataFrame:
    """The whole rows of an episode file: a torn last row (an interrupted eval) is left out, as
    the harness leaves it out when it resumes."""
    data = whole_rows(path)
    return pd.read_csv(io.BytesIO(data)) if data else pd.DataFrame(columns=list(COLUMNS))


def asked_episodes(episodes: pd.DataFrame, seeds: Sequence[int], n_configs: int) -> pd.DataFrame:
    """The rows of `episodes` on `seeds` x configurations 0..n_configs-1."""
    asked = {(int(s), c) for s in seeds for c in range(n_configs)}
    return episodes[[key in asked for key in zip(episodes["task_seed"], episodes["config"])]]


def load_episodes(pipeline: Pipeline, method: str, dynamics: str, seeds: Sequence[int], n_configs: int) -> pd.DataFrame:
    """The episodes of `method` x `dynamics` on `seeds` x configurations; a missing file names itself."""
    path = episodes_path(pipeline, method, dynamics)
    if not path.exists():
        raise FileNotFoundError(f"no episodes of {method}/{dynamics} in {path}; evaluate first "
                                f"(vgmr eval, or make reproduce)")
    return asked_episodes(read_episodes(path), seeds, n_configs)


def summarize_episodes(pipeline: Pipeline) -> pd.DataFrame:
    """The summary of every episode file under `episodes/` (`vgmr eval` writes them), recorded."""
    paths = sorted((pipeline.root / "episodes").glob("*.csv"))
    if not paths:
        raise FileNotFoundError(f"no episode files in {pipeline.root / 'episodes'}; run vgmr eval first")
    return record_summary(pipeline, _read_episodes(paths))


def record_summary(pipeline: Pipeline, episodes: pd.DataFrame) -> pd.DataFrame:
    """Update `summary.csv` (every episode of each method x dynamics in `episodes`) and
    `summary.json`: per row, its task seeds, configurations, the record its episodes were run
    with (`harness.run_records`; none for episodes without one) and the git revision that first
    summarised them. It names no config of its own: summarising reads episodes, it runs nothing.
    Returns the whole updated summary."""
    summary_path = pipeline.root / "summary.csv"
    summary = _merge_summary(summary_path, summarize(episodes))
    text = summary.to_csv(index=False)
    if not summary_path.exists() or summary_path.read_text() != text:  # a committed summary stays untouched
        with writing(summary_path):
            summary_path.write_text(text)
    summary_record = summary_path.with_suffix(".json")
    remedy = "delete it: the next summary writes it again, with the runs it then summarises"
    runs = read_json(summary_record, remedy)["runs"] if summary_record.exists() else {}
    revision = stamp()["git_revision"]
    for (method, dynamics), group in episodes.groupby(["method", "dynamics"], sort=False):
        run = {"seeds": [int(s) for s in group["task_seed"].unique()], "n_configs": int(group["config"].max()) + 1,
               "episodes_digest": _digest(group.sort_values(["task_seed", "config"])),
               "record": _run_record(pipeline, method, dynamics)}
        old = dict(runs.get(f"{method}/{dynamics}", {}))
        first_revision = old.pop("git_revision", revision)
        # the revision that first summarised these episodes, not the latest one that read them
        runs[f"{method}/{dynamics}"] = {**run, "git_revision": first_revision if old == run else revision}
    write_record_if_changed(summary_record, {"runs": runs, **stamp()})
    return summary


def _run_record(pipeline: Pipeline, method: str, dynamics: str) -> dict | None:
    """What `method` x `dynamics`'s episodes were run with, from their file's `.run.json`."""
    return run_records(episodes_path(pipeline, method, dynamics)).get(f"{method}/{dynamics}", {}).get("record")


def _digest(episodes: pd.DataFrame) -> str:
    return hashlib.sha256(episodes.to_csv(index=False).encode()).hexdigest()[:16]


def _merge_summary(path: Path, new: pd.DataFrame) -> pd.DataFrame:
    """Replace the rows of the methods just summarised, keep the others; in the order of
    `METHODS`, then none / sim / diffusion."""
    if path.exists():
        old = _read_summary(path)
        keys = set(zip(new["method"], new["dynamics"]))
        new = pd.concat([old[[k not in keys for k in zip(old["method"], old["dynamics"])]], new], ignore_index=True)
    rank = {(m, d): (i, j) for i, m in enumerate(METHODS) for j, d in enumerate(("none", *DYNAMICS))}
    order = sorted(range(len(new)), key=lambda i: rank.get((new["method"][i], new["dynamics"][i]), (len(rank), 0)))
    return new.iloc[order].reset_index(drop=True)


def _read_summary(path: Path) -> pd.DataFrame:
    try:
        return pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        raise InputError(f"{path} cannot be read ({error}); delete it: the next summary writes it again from "
                         "the episode files") from None


def paper_table(summary: pd.DataFrame) -> str:
    """A summary as a Markdown table beside the paper's numbers (`summary.markdown_table`)."""
    return markdown_table(summary, PAPER)
