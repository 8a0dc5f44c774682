"""One notebook from the command line: `vgmr notebook NAME -p key value`, typed by the parameter's default."""

import json
import os
from pathlib import Path

import nbformat
import papermill
import pytest

from vgmr import notebooks
from vgmr.cli import main
from vgmr.notebooks import FIGURES, KERNEL, PIPELINE, notebook_path, parameter_defaults, typed_parameters
from vgmr.progress import MODE_VARIABLE


def test_every_notebook_declares_literal_parameters():
    for name in (PIPELINE, *FIGURES):
        defaults = parameter_defaults(notebook_path(name))
        assert defaults["scale"] == "default" and "results" in defaults, name


def test_every_cell_has_an_id():
    # nbformat warns about (and will refuse) cells without one, which put warnings in the test log
    for name in (PIPELINE, *FIGURES):
        cells = json.loads(notebook_path(name).read_text())["cells"]
        ids = [cell.get("id") for cell in cells]
        assert all(ids) and len(set(ids)) == len(ids), name


def test_parameters_take_the_type_of_their_default():
    typed = typed_parameters("fig3_success_rates", [("eval_tasks", "20"), ("run_missing", "False"),
                                                    ("methods", "bc,ours")])
    assert typed == {"eval_tasks": 20, "run_missing": False, "methods": "bc,ours"}
    assert typed_parameters("explore_planner", [("num_paths", "8")]) == {"num_paths": 8}  # None default: JSON


@pytest.mark.parametrize("pair, message", [
    (("eval_tasks", "1.5"), "eval_tasks='1.5'; allowed: an? int"),
    (("run_missing", "maybe"), "run_missing='maybe'; allowed: true or false"),
    (("eval_task", "3"), "no parameter 'eval_task'; allowed: scale"),
])
def test_a_bad_parameter_names_itself_and_what_is_allowed(pair, message):
    with pytest.raises(ValueError, match=message):
        typed_parameters("fig3_success_rates", [pair])


def test_the_command_line_refuses_unknown_notebooks_and_suites(capsys):
    with pytest.raises(SystemExit, match="no notebook .*fig9.ipynb; allowed: pipeline"):
        main(["notebook", "fig9"])
    with pytest.raises(SystemExit, match="unknown benchmark suite gpu; allowed: env"):
        main(["bench", "gpu"])


def test_notebook_kernels_run_encrypted_so_ipykernel_does_not_warn_at_each_one(tmp_path, capfd):
    source = tmp_path / "sum.ipynb"
    nbformat.write(nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("print(1 + 1)")]), source)
    papermill.execute_notebook(str(source), str(tmp_path / "out.ipynb"), kernel_name="python3", progress_bar=False,
                               config=KERNEL)
    assert nbformat.read(tmp_path / "out.ipynb", 4).cells[0].outputs[0]["text"] == "2\n"
    assert "without encryption" not in capfd.readouterr().err


def test_every_parameters_line_is_one_papermill_reads():
    # papermill warns "Unable to parse line" at every run for a line with two "=" (one in its comment)
    for name in (PIPELINE, *FIGURES):
        cells = nbformat.read(notebook_path(name), 4).cells
        source = next(c.source for c in cells if "parameters" in c.metadata.get("tags", []))
        assert [line for line in source.splitlines() if line.count("=") > 1] == [], name


@pytest.fixture
def executions(monkeypatch):
    """The notebook executions asked of papermill, each with its parameters and the kernel's progress mode."""
    calls = []

    def execute(source, target, parameters, **kwargs):
        calls.append({"target": target, "parameters": parameters, "mode": os.environ.get(MODE_VARIABLE)})

    monkeypatch.setattr(papermill, "execute_notebook", execute)
    monkeypatch.delenv(MODE_VARIABLE, raising=False)
    return calls


def test_a_scale_given_as_a_parameter_files_the_copy_and_sizes_under_that_scale(tmp_path, executions):
    (executed,) = notebooks.run(["fig4c_advantage_hist"], "default", str(tmp_path), parameters={"scale": "smoke"})
    assert executed == tmp_path / "smoke" / "notebooks" / "fig4c_advantage_hist.ipynb"
    parameters = executions[0]["parameters"]
    assert parameters["scale"] == "smoke" and parameters["eval_tasks"] == notebooks.SMOKE["eval_tasks"]
    assert parameters["figures"] == f"{tmp_path}/smoke/figures"


def test_kernels_print_progress_as_lines_and_the_callers_setting_is_kept(tmp_path, executions, monkeypatch):
    notebooks.run(["fig4c_advantage_hist"], "smoke", str(tmp_path))
    assert executions[-1]["mode"] == "lines" and MODE_VARIABLE not in os.environ
    monkeypatch.setenv(MODE_VARIABLE, "bar")
    notebooks.run(["fig4c_advantage_hist"], "smoke", str(tmp_path))
    assert executions[-1]["mode"] == "bar"


def images(cell) -> int:
    return sum("image/png" in output.get("data", {}) for output in cell.outputs)


def check_shown(book) -> None:
    """Every cell that draws a figure shows one; no stream holds a bar's frames or tqdm's widget warning."""
    drawing = [cell for cell in book.cells if cell.cell_type == "code" and ("fig.save(" in cell.source or
                                                                            "_figure(" in cell.source)]
    assert drawing and [cell.source for cell in drawing if images(cell) < 1] == []
    streams = "".join(o.get("text", "") for cell in book.cells if cell.cell_type == "code" for o in cell.outputs)
    assert "\r" not in streams and "IProgress" not in streams


def test_a_figure_notebook_at_smoke_shows_its_table_and_its_figure_and_saves_it(tmp_path):
    (executed,) = notebooks.run(["fig3_success_rates"], "smoke", str(tmp_path),
                                parameters={"methods": "random", "processes": 1})
    book = nbformat.read(executed, 4)
    check_shown(book)
    outputs = [output for cell in book.cells if cell.cell_type == "code" for output in cell.outputs]
    tables = [output for output in outputs if "text/html" in output.get("data", {})]
    assert tables and "success_rate" in tables[0]["data"]["text/html"]
    assert {path.name for path in (tmp_path / "smoke" / "figures").iterdir()} == {"fig3_success_rates.png",
                                                                                   "fig3_success_rates.pdf"}


def test_explore_planner_shows_a_step_and_walks_to_the_next(tmp_path):
    # the shipped default models, with the simulator's futures and true Δd: no critic, no diffusion
    (executed,) = notebooks.run(["explore_planner"], "default", str(tmp_path),
                                parameters={"dynamics": "sim", "value": "oracle", "num_paths": 2})
    book = nbformat.read(executed, 4)
    check_shown(book)
    walk = book.cells[-1]
    assert images(walk) == 3 and "step 1," in "".join(o.get("text", "") for o in walk.outputs)


def test_a_notebook_in_jupyter_works_from_the_repository_root(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # where Jupyter would start the kernel: the notebook's folder
    assert notebooks.at_repository_root() == notebooks.NOTEBOOKS.parent == Path.cwd().resolve()
