"""`vgmr reproduce`: data -> training -> evaluation -> figures, each stage skipped when up to date.

The training stages run first; then the notebooks run in order (the pipeline notebook
records every model's validation metrics; each figure notebook evaluates its methods,
resuming finished episodes, and plots). Executed notebooks go to
`results/<scale>/notebooks/`, figures to `figures/`.

Each step's wall time is printed and saved to `results/<scale>/reproduce.json` as soon as
the step ends, one entry per call: a run that is interrupted and resumed
keeps the times of every call, and `total_seconds` adds them up per step.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path

from vgmr import notebooks
from vgmr.config import load_config
from vgmr.errors import read_json
from vgmr.provenance import stamp, write_json_atomic
from vgmr.training.pipeline import Pipeline


class StepTimes:
    """The wall time of every step of this call, appended to the record of earlier calls."""

    def __init__(self, path: Path, scale: str):
        self.path, self.scale = path, scale
        remedy = "delete it: the next call starts a new record of step times"
        self.record = read_json(path, remedy) if path.exists() else {"calls": []}
        started = stamp()
        self.call = {"git_revision": started["git_revision"], "started_at": started["written_at"], "seconds": {}}
        self.record["calls"].append(self.call)

    @contextmanager
    def measure(self, step: str):
        start = time.perf_counter()
        yield
        seconds = round(time.perf_counter() - start, 1)
        print(f"[reproduce {self.scale}] {step}: {seconds:.0f} s", flush=True)
        self.call["seconds"][step] = seconds
        totals: dict[str, float] = {}
        for call in self.record["calls"]:
            for name, value in call["seconds"].items():
                totals[name] = round(totals.get(name, 0.0) + value, 1)
        write_json_atomic(self.path, {**self.record, "total_seconds": totals})


def reproduce(scale: str, results: str = "results") -> None:
    """Every training stage of `scale`, then the pipeline notebook and every figure notebook."""
    pipeline = Pipeline(load_config(scale), results)
    times = StepTimes(pipeline.root / "reproduce.json", scale)
    pipeline.run_all(measure=times.measure)
    pipeline.write_record()
    for name in (notebooks.PIPELINE, *notebooks.FIGURES):
        with times.measure(f"notebook {name}"):
            notebooks.run([name], scale, results)
