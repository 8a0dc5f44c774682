import json

import pandas as pd

from vgmr.config import load_config
from vgmr.evaluation import experiments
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
