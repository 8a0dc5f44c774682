"""Execute the notebooks with papermill: `vgmr notebook NAME`, `vgmr figures` and `vgmr reproduce`.

Executed copies go to `<results>/<scale>/notebooks/`; the committed notebooks stay clean.
The figure notebooks evaluate the episodes they miss first (`make reproduce`, whose run folder
is their results root and holds their figures), or with `--no-eval` plot only the episodes
already run (`make figures`). At `smoke` the runs are tiny (two eval tasks, short episodes)
and the figures go under `<results>/smoke/figures/`, so that a smoke run never overwrites the
real figures.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import papermill
import zmq
from traitlets.config import Config as KernelConfig

from vgmr.config import Config, load_config
from vgmr.progress import MODE_VARIABLE

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"
PIPELINE = "pipeline"
FIGURES = ("fig3_success_rates", "fig4a_inference_time", "fig4b_aggregation_ablation",
           "fig4c_advantage_hist", "fig2b_early_exit", "explore_planner")
SMOKE = {"eval_tasks": 2, "eval_configs": 1, "max_steps": 6, "mcts_tasks": 1, "heldout_tasks": 2, "validation_rows": 8,
         "num_paths": 2, "horizon": 2}
# The kernel runs beside papermill, over TCP on localhost; CurveZMQ keys encrypt it where pyzmq has them, which
# also keeps ipykernel from warning about plain-text transport at every notebook.
KERNEL = KernelConfig(KernelManager={"transport_encryption": "auto" if zmq.has("curve") else "disabled"})


def run(names: list[str], scale: str, results: str = "results", figures: str | None = None,
        run_missing: bool = True, parameters: dict[str, Any] | None = None) -> list[Path]:
    """Execute `names` in order with scale / results / figures / run_missing (and smoke's small
    sizes) as parameters, then `parameters` (each must be one the notebook declares). A `scale`
    or `results` among `parameters` stands for the argument, so that the executed copies, the
    figures and smoke's sizes follow the scale the notebooks run at."""
    parameters = dict(parameters or {})
    scale, results = parameters.pop("scale", scale), parameters.pop("results", results)
    figures = figures or (f"{results}/{scale}/figures" if scale == "smoke" else "figures")
    out_dir = Path(results) / scale / "notebooks"
    out_dir.mkdir(parents=True, exist_ok=True)
    executed = []
    for name in names:
        source = notebook_path(name)
        declared = _parameter_names(source)
        unknown = sorted(set(parameters) - declared)
        if unknown:
            raise ValueError(f"notebook {name} has no parameter {', '.join(unknown)}; "
                             f"allowed: {', '.join(sorted(declared))}")
        wanted = {"scale": scale, "results": results, "figures": figures, "run_missing": run_missing,
                  **(SMOKE if scale == "smoke" else {})}
        params = {**{k: v for k, v in wanted.items() if k in declared}, **parameters}
        print(f"[notebooks] {name} {params}", flush=True)
        target = out_dir / f"{name}.ipynb"
        with _kernel_environment():
            papermill.execute_notebook(str(source), str(target), parameters=params, kernel_name="python3",
                                       progress_bar=False, cwd=str(NOTEBOOKS.parent), config=KERNEL)
        executed.append(target)
    return executed


@contextlib.contextmanager
def _kernel_environment() -> Iterator[None]:
    """Progress bars of whole lines in the kernels started meanwhile (they inherit the environment):
    no one watches a papermill kernel, and its executed copy would keep every frame of a redrawn
    bar. A mode the caller set is kept."""
    before = os.environ.get(MODE_VARIABLE)
    os.environ[MODE_VARIABLE] = before or "lines"
    try:
        yield
    finally:
        if before is None:
            del os.environ[MODE_VARIABLE]


BOOLEANS = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}


def _typed(key: str, text: str, default: Any) -> Any:
    import json

    if isinstance(default, bool):
        if text.lower() not in BOOLEANS:
            raise ValueError(f"notebook parameter {key}={text!r}; allowed: true or false")
        return BOOLEANS[text.lower()]
    if default is None:  # no type to follow: a JSON literal, else the text
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            return text
    try:
        return type(default)(text)
    except ValueError:
        raise ValueError(f"notebook parameter {key}={text!r}; allowed: a {type(default).__name__}") from None


def at_repository_root() -> Path:
    """Work from the repository root, as `vgmr notebook` runs every notebook, so that relative
    paths (`results`, `figures`) name the same folders in Jupyter, which starts a notebook's
    kernel in `notebooks/`; the root."""
    os.chdir(NOTEBOOKS.parent)
    return NOTEBOOKS.parent


def notebook_path(name: str) -> Path:
    source = NOTEBOOKS / f"{name}.ipynb"
    if not source.is_file():
        raise FileNotFoundError(f"no notebook {source}; allowed: {PIPELINE}, {', '.join(FIGURES)}")
    return source


def notebook_config(scale: str, **overrides: Any) -> Config:
    """The configuration of `scale` with a notebook's `section__field` parameters applied; a
    parameter left None keeps the preset's value, so notebooks never copy config defaults."""
    return load_config(scale, **{key: value for key, value in overrides.items() if value is not None})


def evaluation_config(scale: str) -> Config:
    """The configuration that the figure notebooks evaluate with under `run`: every one passes its
    `max_steps` as `env__max_steps`, which only smoke's sizes set."""
    return notebook_config(scale, env__max_steps=SMOKE["max_steps"] if scale == "smoke" else None)


def _parameter_names(path: Path) -> set[str]:
    """Names assigned in the notebook's `parameters` cell (papermill injects only known ones here)."""
    return set(parameter_defaults(path))


def parameter_defaults(path: Path) -> dict[str, Any]:
    """{name: default} of the notebook's `parameters` cell, whose lines are `name = literal  # doc`."""
    import ast

    import nbformat

    book = nbformat.read(path, as_version=4)
    cell = next(c for c in book.cells if "parameters" in c.metadata.get("tags", []))
    tree = ast.parse(cell.source)
    return {node.targets[0].id: ast.literal_eval(node.value) for node in tree.body
            if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name)}


def typed_parameters(name: str, pairs: list[tuple[str, str]]) -> dict[str, Any]:
    """Command-line `-p key value` pairs of notebook `name`, each converted to the type of its
    default (a None default takes JSON, else text); a value that does not fit names the
    parameter, the value and the type."""
    defaults = parameter_defaults(notebook_path(name))
    out = {}
    for key, text in pairs:
        if key not in defaults:
            raise ValueError(f"notebook {name} has no parameter {key!r}; allowed: {', '.join(defaults)}")
        out[key] = _typed(key, text, defaults[key])
    return out
