"""One notebook from the command line: `vgmr notebook NAME -p key value`, typed by the parameter's default."""

import json

import nbformat
import papermill
import pytest

from vgmr.cli import main
from vgmr.notebooks import FIGURES, KERNEL, PIPELINE, notebook_path, parameter_defaults, typed_parameters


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
