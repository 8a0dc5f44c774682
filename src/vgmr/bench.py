"""`vgmr bench [SUITE ...]`: run the benchmarks and print their figures (`make bench`)."""

from __future__ import annotations

import importlib

from vgmr.provenance import host, measured

SUITES = ("env", "models", "planner", "training", "stages")


def run_suites(suites: list[str] | tuple[str, ...] = SUITES) -> None:
    """Run each benchmark suite (all of `SUITES` by default) and print its figures as they come."""
    unknown = sorted(set(suites) - set(SUITES))
    if unknown:
        raise ValueError(f"unknown benchmark suite {', '.join(unknown)}; allowed: {', '.join(SUITES)}")
    print(f"[bench] on {host()}", flush=True)
    for suite in suites:
        try:
            module = importlib.import_module(f"vgmr.benchmarks.{suite}")
        except ModuleNotFoundError as error:
            if error.name != f"vgmr.benchmarks.{suite}":
                raise
            print(f"[{suite}] not built yet")
            continue
        with measured() as took:
            for name, value, unit in module.run():
                print(f"[{suite}] {name}: {value:.3g} {unit}", flush=True)
        if took.stolen_percent is not None:  # a shared host that steals time slows every figure above
            print(f"[{suite}] CPU time stolen by the host meanwhile: {took.stolen_percent:.3g} %", flush=True)
