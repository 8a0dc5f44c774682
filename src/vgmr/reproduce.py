"""`vgmr reproduce`: data -> training -> evaluation -> figures, each stage skipped when up to date.

The training stages run first; then the notebooks run in order (the pipeline notebook
records every model's validation metrics; each figure notebook evaluates its methods,
resuming finished episodes, and plots). Executed notebooks go to
`results/<scale>/notebooks/`, figures to `figures/`.

Each step's wall time is printed and saved as soon as the step ends, in a file of its own
for each call, `results/<scale>/reproduce/<start time>.json`: a call never rewrites an
earlier call's (or a committed) record, a run that is interrupted and resumed keeps the times
of every call, and `total_seconds` adds them up per step.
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
    """The wall time of every step of this call, in `folder`/<start time>.json."""

    def __init__(self, folder: Path, scale: str):
        self.scale = scale
        started = stamp()
        self.call = {"git_revision": started["git_revision"], "started_at": started["written_at"], "seconds": {}}
        # 2026-01-01T00:00:00+00:00 -> 2026-01-01T000000Z: a file name without ':' or '+'
        self.path = Path(folder) / f"{started['written_at'].replace(':', '').replace('+0000', 'Z')}.json"

    @contextmanager
    def measure(self, step: str):
        start = time.perf_counter()
        yield
        seconds = round(time.perf_counter() - start, 1)
        print(f"[reproduce {self.scale}] {step}: {seconds:.0f} s", flush=True)
        self.call["seconds"][step] = seconds
        write_json_atomic(self.path, self.call)


def total_seconds(folder: Path) -> dict[str, float]:
    """The wall seconds of each step, added up over every call recorded in `folder`."""
    totals: dict[str, float] = {}
    for path in sorted(Path(folder).glob("*.json")):
        call = read_json(path, "delete it: it holds one call's step times, which are then lost")
        for name, value in call["seconds"].items():
            totals[name] = round(totals.get(name, 0.0) + value, 1)
    return totals


def reproduce(scale: str, results: str = "results") -> None:
    """Every training stage of `scale`, then the pipeline notebook and every figure notebook."""
    pipeline = Pipeline(load_config(scale), results)
    times = StepTimes(pipeline.root / "reproduce", scale)
    pipeline.run_all(measure=times.measure)
    pipeline.write_record()
    for name in (notebooks.PIPELINE, *notebooks.FIGURES):
        with times.measure(f"notebook {name}"):
            notebooks.run([name], scale, results)
