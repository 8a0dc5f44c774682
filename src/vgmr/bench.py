"""`python -m vgmr.bench`: run every benchmark and print its figures (`make bench`)."""

from __future__ import annotations

import importlib
import sys

SUITES = ("env", "models", "planner", "training")


def main(argv: list[str] | None = None) -> int:
    suites = (argv if argv is not None else sys.argv[1:]) or SUITES
    for suite in suites:
        try:
            module = importlib.import_module(f"vgmr.benchmarks.{suite}")
        except ModuleNotFoundError as error:
            if error.name != f"vgmr.benchmarks.{suite}":
                raise
            print(f"[{suite}] not built yet")
            continue
        for name, value, unit in module.run():
            print(f"[{suite}] {name}: {value:.3g} {unit}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
