import json

import pandas as pd
import pytest

from vgmr.config import load_config
from vgmr.evaluation import experiments, harness
from vgmr.training.pipeline import Pipeline


def test_a_figure_on_fewer_tasks_summarises_only_those_and_the_record_keeps_every_episode(tmp_path):
    pipeline = Pipeline(load_config("smoke", env__max_steps=2), tmp_path)
    experiments.run_methods(pipeline, [("random", "none")], [0, 1, 2], n_configs=1)
    shown = experiments.run_methods(pipeline, [("random", "none")], [0, 1], n_configs=1)

    assert shown["n_episodes"].tolist() == [2]
    recorded = pd.read_csv(tmp_path / "smoke" / "summary.csv")
    assert recorded["n_episodes"].tolist() == [3]
    runs = json.loads((tmp_path / "smoke" / "summary.json").read_text())["runs"]
    assert runs["random/none"]["seeds"] == [0, 1, 2] and runs["random/none"]["n_configs"] == 1


def test_paper_table_puts_each_row_beside_the_papers_number():
    summary = pd.DataFrame([
        {"method": "ours", "dynamics": "diffusion", "n_episodes": 100, "success_rate": 0.12, "ci_low": 0.07,
         "ci_high": 0.198, "sec_per_step": 0.5, "reflect_rate": 0.4},
        {"method": "ours_proposal_only", "dynamics": "none", "n_episodes": 50, "success_rate": 0.0, "ci_low": 0.0,
         "ci_high": 0.07, "sec_per_step": 0.03, "reflect_rate": 0.0},
    ])
    lines = experiments.paper_table(summary).splitlines()
    assert lines[2] == "| ours | diffusion | 100 | 12 (7-20) | 81.2 | 0.500 | 10.8 | 0.40 |"
    assert lines[3] == "| ours_proposal_only | none | 50 | 0 (0-7) | — | 0.030 | — | 0.00 |"


def test_vgmr_summary_summarises_every_episode_file(tmp_path, capsys):
    from vgmr import cli

    with pytest.raises(SystemExit, match="no episode files"):
        cli.main(["summary", "--scale", "smoke", "--results", str(tmp_path)])
    pipeline = Pipeline(load_config("smoke", env__max_steps=2), tmp_path)
    experiments.run_methods(pipeline, [("random", "none")], [0, 1], n_configs=1)
    (tmp_path / "smoke" / "episodes" / "mcts_none.csv").touch()  # an eval killed before its header
    cli.main(["summary", "--scale", "smoke", "--results", str(tmp_path)])
    out = capsys.readouterr().out
    assert "| random | none | 2 | 0 (0-" in out and "| mcts |" not in out


def test_vgmr_summary_names_a_corrupt_run_record(tmp_path):
    from vgmr import cli

    pipeline = Pipeline(load_config("smoke", env__max_steps=2), tmp_path)
    experiments.run_methods(pipeline, [("random", "none")], [0], n_configs=1)
    record = harness.record_path(experiments.episodes_path(pipeline, "random", "none"))
    record.write_text("{oops")
    with pytest.raises(SystemExit, match=f"vgmr summary: {record} is not valid JSON"):
        cli.main(["summary", "--scale", "smoke", "--results", str(tmp_path)])


def test_without_run_missing_nothing_is_evaluated_and_finished_episodes_are_plotted(tmp_path):
    pipeline = Pipeline(load_config("smoke", env__max_steps=2), tmp_path)
    assert experiments.run_methods(pipeline, [("random", "none")], [0, 1], 1, run_missing=False).empty
    assert not experiments.episodes_path(pipeline, "random", "none").exists()
    with pytest.raises(FileNotFoundError, match="random_none.csv"):
        experiments.load_episodes(pipeline, "random", "none", [0, 1], 1)

    experiments.run_methods(pipeline, [("random", "none")], [0], 1)
    shown = experiments.run_methods(pipeline, [("random", "none")], [0, 1], 1, run_missing=False)
    assert shown["n_episodes"].tolist() == [1]  # seed 1 was never run, and is not run now
    assert experiments.load_episodes(pipeline, "random", "none", [0, 1], 1)["task_seed"].tolist() == [0]


def test_episodes_of_another_config_are_never_plotted_as_current_and_only_plotted_with_a_warning(tmp_path, capsys):
    run = [("random", "none")]
    experiments.run_methods(Pipeline(load_config("smoke", env__max_steps=2), tmp_path), run, [0, 1], 1)
    longer = Pipeline(load_config("smoke", env__max_steps=3), tmp_path)
    out = experiments.episodes_path(longer, "random", "none")
    with pytest.raises(ValueError, match=rf"{out}: .*env.max_steps: 2 -> 3"):
        experiments.run_methods(longer, run, [0, 1], 1)  # no episode missing, yet not those of this config

    capsys.readouterr()
    shown = experiments.run_methods(longer, run, [0, 1], 1, run_missing=False)
    assert shown["n_episodes"].tolist() == [2]
    assert capsys.readouterr().err == (f"warning: {out} is stale: config changed; its episodes are plotted as "
                                       "they are\n")


def test_the_summary_file_lists_methods_in_the_papers_order(tmp_path):
    pipeline = Pipeline(load_config("smoke", env__max_steps=1), tmp_path)
    experiments.run_methods(pipeline, [("random", "none")], [0], 1)
    bc = pd.read_csv(experiments.episodes_path(pipeline, "random", "none")).assign(method="bc")
    experiments.record_summary(pipeline, bc)
    assert pd.read_csv(tmp_path / "smoke" / "summary.csv")["method"].tolist() == ["random", "bc"]


@pytest.mark.parametrize("eval_tasks", [-1, 0, 101, 1.5, "ten"])
def test_a_notebooks_task_count_out_of_range_is_an_error_naming_it(eval_tasks):
    with pytest.raises(ValueError, match=rf"eval_tasks={eval_tasks!r}; allowed: "):
        experiments.eval_seeds(eval_tasks)
    assert experiments.eval_seeds(3) == experiments.load_seeds("eval")[:3]


def test_unknown_method_or_dynamics_names_are_errors_listing_the_allowed_ones(tmp_path):
    assert experiments.method_runs("bc, ours", "sim,diffusion") == [("bc", "none"), ("ours", "sim"),
                                                                    ("ours", "diffusion")]
    with pytest.raises(ValueError, match="unknown method 'ourz'; allowed: random, zero_shot, mcts"):
        experiments.method_runs("bc,ourz", "sim")
    with pytest.raises(ValueError, match="dynamics 'simm' for ours; allowed: sim, diffusion"):
        experiments.method_runs("ours", "simm")
    with pytest.raises(ValueError, match="methods='' names no method"):
        experiments.method_runs("", "sim")
    pipeline = Pipeline(load_config("smoke", env__max_steps=1), tmp_path)
    with pytest.raises(ValueError, match="unknown method 'ourz'"):  # before anything runs or is skipped
        experiments.run_methods(pipeline, [("random", "none"), ("ourz", "none")], [0], 1, run_missing=False)


def test_a_torn_last_row_is_left_out_of_the_figures_and_a_damaged_summary_names_itself(tmp_path):
    pipeline = Pipeline(load_config("smoke", env__max_steps=1), tmp_path)
    experiments.run_methods(pipeline, [("random", "none")], [0, 1], 1)
    path = experiments.episodes_path(pipeline, "random", "none")
    path.write_bytes(path.read_bytes()[:-9])  # an eval killed mid-row
    assert experiments.load_episodes(pipeline, "random", "none", [0, 1], 1)["task_seed"].tolist() == [0]
    (tmp_path / "smoke" / "summary.json").write_text("{")
    with pytest.raises(ValueError, match=r"summary.json is not valid JSON .*; delete it"):
        experiments.summarize_episodes(pipeline)


def test_summarising_the_same_episodes_again_rewrites_nothing(tmp_path):
    pipeline = Pipeline(load_config("smoke", env__max_steps=1), tmp_path)
    experiments.run_methods(pipeline, [("random", "none")], [0, 1], 1)
    files = [tmp_path / "smoke" / name for name in ("summary.csv", "summary.json")]
    before = [path.read_bytes() for path in files]
    experiments.summarize_episodes(pipeline)
    assert [path.read_bytes() for path in files] == before
    experiments.run_methods(pipeline, [("random", "none")], [0, 1, 2], 1)  # new episodes: a new summary
    assert json.loads(files[1].read_text())["runs"]["random/none"]["seeds"] == [0, 1, 2]


def test_the_summary_record_names_each_runs_own_record_and_no_config_of_its_own(tmp_path):
    pipeline = Pipeline(load_config("smoke", env__max_steps=1), tmp_path)
    experiments.run_methods(pipeline, [("random", "none")], [0], 1)
    run_records = json.loads(harness.record_path(experiments.episodes_path(pipeline, "random", "none")).read_text())
    summary = json.loads((tmp_path / "smoke" / "summary.json").read_text())
    assert "config" not in summary
    assert summary["runs"]["random/none"]["record"] == run_records["random/none"]["record"]
