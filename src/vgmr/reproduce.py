"""`make reproduce`: every stage of the paper artefact in order, each skipped when up to date.

Training stages run through `vgmr.training.pipeline` and print their wall time. The
evaluation and figure stages are not built yet: the command says so and fails, so that a
partial artefact is never mistaken for a complete one.
"""

from __future__ import annotations

import argparse
import time

from vgmr.config import load_config
from vgmr.training.pipeline import STAGES, Pipeline

NOT_BUILT = ("evaluate", "figures")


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
    print(f"[reproduce {args.scale}] stages not built yet: {', '.join(NOT_BUILT)} (see the README's status)")
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
