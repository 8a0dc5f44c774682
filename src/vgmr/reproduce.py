"""`make reproduce`: data -> training -> evaluation -> figures, each stage skipped when up to date.

The training stages run first and print their wall time; then the notebooks run in
order (the pipeline notebook records every model's validation metrics; each figure
notebook evaluates its methods, resuming finished episodes, and plots). Executed
notebooks go to `results/<scale>/notebooks/`, figures to `figures/`.
"""

from __future__ import annotations

import argparse
import time

from vgmr import notebooks
from vgmr.config import load_config
from vgmr.training.pipeline import STAGES, Pipeline


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scale", default="default")
    parser.add_argument("--results", default="results")
    args = parser.parse_args(argv)
    pipeline = Pipeline(load_config(args.scale), args.results)
    for stage in STAGES:
        start = time.perf_counter()
        pipeline.run(stage)
        print(f"[reproduce {args.scale}] {stage}: {time.perf_counter() - start:.0f} s", flush=True)
    pipeline.write_record()
    for name in (notebooks.PIPELINE, *notebooks.FIGURES):
        start = time.perf_counter()
        notebooks.run([name], args.scale, args.results)
        print(f"[reproduce {args.scale}] notebook {name}: {time.perf_counter() - start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
