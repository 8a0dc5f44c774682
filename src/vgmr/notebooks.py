"""Execute the notebooks with papermill: `make smoke` (every notebook at smoke) and `make figures`.

Executed copies go to `results/<scale>/notebooks/`; the committed notebooks stay clean.
The figure notebooks evaluate the episodes they miss first (`make reproduce`), or with
`--no-eval` plot only the episodes already run (`make figures`).
At `smoke` the runs are tiny (two eval tasks, short episodes) and the figures go under
`results/smoke/figures/`, so that a smoke run never overwrites the real figures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import papermill

from vgmr.errors import in_one_line

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"
PIPELINE = "pipeline"
FIGURES = ("fig3_success_rates", "fig4a_inference_time", "fig4b_aggregation_ablation",
           "fig4c_advantage_hist", "fig2b_early_exit", "explore_planner")
SMOKE = {"eval_tasks": 2, "eval_configs": 1, "max_steps": 6, "mcts_tasks": 1, "heldout_tasks": 2, "validation_rows": 8,
         "num_paths": 2, "horizon": 2}


def run(names: list[str], scale: str, results: str = "results", figures: str | None = None,
        run_missing: bool = True) -> list[Path]:
    """Execute `names` in order with scale / results / figures / run_missing (and smoke's small
    sizes) as parameters."""
    figures = figures or (f"{results}/{scale}/figures" if scale == "smoke" else "figures")
    out_dir = Path(results) / scale / "notebooks"
    out_dir.mkdir(parents=True, exist_ok=True)
    executed = []
    for name in names:
        source = NOTEBOOKS / f"{name}.ipynb"
        if not source.exists():
            raise FileNotFoundError(f"no notebook {source}; allowed: {PIPELINE}, {', '.join(FIGURES)}")
        declared = _parameter_names(source)
        wanted = {"scale": scale, "results": results, "figures": figures, "run_missing": run_missing,
                  **(SMOKE if scale == "smoke" else {})}
        params = {k: v for k, v in wanted.items() if k in declared}
        print(f"[notebooks] {name} {params}", flush=True)
        target = out_dir / f"{name}.ipynb"
        papermill.execute_notebook(str(source), str(target), parameters=params, kernel_name="python3",
                                   progress_bar=False, cwd=str(NOTEBOOKS.parent))
        executed.append(target)
    return executed


def _parameter_names(path: Path) -> set[str]:
    """Names assigned in the notebook's `parameters` cell (papermill injects only known ones here)."""
    import nbformat

    book = nbformat.read(path, as_version=4)
    cell = next(c for c in book.cells if "parameters" in c.metadata.get("tags", []))
    return {line.split("=")[0].strip() for line in cell.source.splitlines() if "=" in line and not line.startswith("#")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scale", default="default")
    parser.add_argument("--results", default="results")
    parser.add_argument("--only", nargs="*", help="notebook names (default: the pipeline, then every figure)")
    parser.add_argument("--figures-only", action="store_true", help="skip the pipeline notebook")
    parser.add_argument("--no-eval", action="store_true", help="evaluate nothing: plot the episodes already run")
    args = parser.parse_args(argv)
    names = args.only or ([] if args.figures_only else [PIPELINE]) + list(FIGURES)
    return in_one_line("notebooks", lambda: _run_all(names, args))


def _run_all(names: list[str], args: argparse.Namespace) -> int:
    run(names, args.scale, args.results, run_missing=not args.no_eval)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
