"""`vgmr bench [SUITE ...]`: run the benchmarks and print their figures (`make bench`)."""

from __future__ import annotations

import importlib

SUITES = ("env", "models", "planner", "training", "stages")


def run_suites(suites: list[str] | tuple[str, ...] = SUITES) -> None:
    """Run each benchmark suite (all of `SUITES` by default) and print its figures as they come."""
    unknown = sorted(set(suites) - set(SUITES))
    if unknown:
        raise ValueError(f"unknown benchmark suite {', '.join(unknown)}; allowed: {', '.join(SUITES)}")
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
