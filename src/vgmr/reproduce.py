"""`vgmr reproduce`: data -> training -> evaluation -> figures in a run folder, each step skipped when up to date.

A run folder, `results/<scale>/runs/<name>/` (by default today's UTC date, so that a rerun
the same day resumes), is a results root of its own: the data, checkpoints, episodes,
summary, executed notebooks and figures of the run all go under `<name>/<scale>/`, and the
run evaluates only the models it trained. The training stages run first; then every episode
file of the run that is stale is set aside (`evaluation.run_folder`); then the notebooks run
in order (the pipeline notebook records every model's validation metrics; each figure
notebook evaluates its methods, resuming finished episodes, and plots). At the end each
episode file of the run is paired with the committed one of the same name
(`results/<scale>/episodes/`), printed and kept in `committed_comparison.json`.

Each step's wall time, and the share of the CPU time a shared host stole meanwhile, is printed
and saved as soon as the step ends, in a file of its own for each call, `<run>/<scale>/reproduce/
<start time>.json`, which names the CPU: a call never rewrites an earlier call's (or a committed)
record, a run that is interrupted and resumed keeps the times of every call, and
`total_seconds` adds them up per step.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

from vgmr import notebooks
from vgmr.config import load_config
from vgmr.errors import read_json
from vgmr.evaluation.run_folder import compare_with_committed, set_aside_stale
from vgmr.models.store import CheckpointStore
from vgmr.provenance import file_name_time, measured, stamp, write_json_atomic, write_record_if_changed
from vgmr.training.pipeline import Pipeline


class StepTimes:
    """The wall time of every step of this call, and the share of the CPU time the host stole
    meanwhile (`provenance.measured`; None off Linux), in `folder`/<start time>.json. A step that
    raised (an interrupted stage) keeps the time it ran, named under "interrupted": the call that
    resumes it does the rest, so the calls' times add up to what the step cost. A running step is
    saved as interrupted every `save_every` seconds, so that a call killed without warning (SIGKILL,
    a host shut down) keeps all but the last of them."""

    def __init__(self, folder: Path, scale: str, save_every: float = 60.0):
        self.scale, self.save_every = scale, save_every
        started = stamp()
        self.call = {"git_revision": started["git_revision"], "started_at": started["written_at"],
                     "host": started["host"], "seconds": {}, "stolen_percent": {}, "interrupted": []}
        self.path = Path(folder) / f"{file_name_time(started['written_at'])}.json"
        self.finished: dict[str, bool] = {}  # step -> whether it ended without raising

    @contextmanager
    def measure(self, step: str):
        ended = threading.Event()
        saver = threading.Thread(target=self._save_while_running, args=(step, time.perf_counter(), ended), daemon=True)
        saver.start()
        try:
            with measured() as took:
                yield
        finally:
            ended.set()
            saver.join()
            print(f"[reproduce {self.scale}] {step}: {took}{'' if took.finished else ', interrupted'}", flush=True)
            self._save(step, took.seconds, took.stolen_percent, finished=took.finished)

    def _save_while_running(self, step: str, started: float, ended: threading.Event) -> None:
        while not ended.wait(self.save_every):
            self._save(step, round(time.perf_counter() - started, 1), None, finished=False)

    def _save(self, step: str, seconds: float, stolen_percent: float | None, finished: bool) -> None:
        self.call["seconds"][step] = seconds
        self.call["stolen_percent"][step] = stolen_percent
        self.finished[step] = finished
        self.call["interrupted"] = [name for name, done in self.finished.items() if not done]
        write_json_atomic(self.path, self.call)


def total_seconds(folder: Path) -> dict[str, float]:
    """The wall seconds of each step, added up over every call recorded in `folder`."""
    totals: dict[str, float] = {}
    for path in sorted(Path(folder).glob("*.json")):
        call = read_json(path, "delete it: it holds one call's step times, which are then lost")
        for name, value in call["seconds"].items():
            totals[name] = round(totals.get(name, 0.0) + value, 1)
    return totals


def run_folder(results: str | Path, scale: str, run: str | None = None) -> Path:
    """`<results>/<scale>/runs/<run>/`, the results root of one reproduction (`run` None: today's UTC date)."""
    run = datetime.now(timezone.utc).date().isoformat() if run is None else run
    if not run or run in (".", "..") or "/" in run:
        raise ValueError(f"run name {run!r}; allowed: a folder name, without '/'")
    return Path(results) / scale / "runs" / run


def reproduce(scale: str, results: str = "results", run: str | None = None) -> Path:
    """Every training stage of `scale` in the run folder, its stale episode files set aside, the pipeline
    notebook and every figure notebook, then each episode file beside the committed one; the
    run's `<scale>/` folder."""
    root = run_folder(results, scale, run)
    pipeline = Pipeline(load_config(scale), root)
    times = StepTimes(pipeline.root / "reproduce", scale)
    pipeline.run_all(measure=times.measure)
    pipeline.write_record()
    # stale against the records the notebooks would write now, which at smoke hold its shorter episodes
    set_aside_stale(CheckpointStore(notebooks.evaluation_config(scale), root), pipeline.root / "episodes")
    for name in (notebooks.PIPELINE, *notebooks.FIGURES):
        with times.measure(f"notebook {name}"):
            notebooks.run([name], scale, str(root), figures=str(pipeline.root / "figures"))
    committed = Path(results) / scale / "episodes"
    records, lines = compare_with_committed(pipeline.root / "episodes", committed)
    print(f"[reproduce {scale}] the run's episodes beside the committed ones in {committed}:", flush=True)
    for line in lines:
        print(f"  {line}", flush=True)
    write_record_if_changed(pipeline.root / "committed_comparison.json",
                            {"committed": str(committed), "files": records, **stamp()})
    return pipeline.root
