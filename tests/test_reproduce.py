"""`make reproduce` works in a run folder of its own, evaluates what it trained and keeps the wall time of every
step across interrupted and resumed calls."""

import itertools
import json
import shutil
import time
from datetime import datetime, timezone

import pytest

from vgmr import notebooks, provenance, reproduce
from vgmr.agents.catalogue import agent_record
from vgmr.config import load_config
from vgmr.evaluation import experiments
from vgmr.evaluation.harness import record_path, run_records
from vgmr.evaluation.run_folder import set_aside_stale
from vgmr.evaluation.status import file_status
from vgmr.models.store import CheckpointStore
from vgmr.reproduce import StepTimes
from vgmr.training.pipeline import Pipeline


def test_step_times_survive_an_interruption_keep_its_time_and_add_up_over_calls(tmp_path, monkeypatch):
    clock = itertools.count(step=5.0)  # every reading 5 s after the last: each step "takes" 5 s
    monkeypatch.setattr(provenance.time, "perf_counter", lambda: next(clock))
    stamps = iter(["2026-01-01T00:00:00+00:00", "2026-01-01T01:00:00+00:00"])
    monkeypatch.setattr(reproduce, "stamp",
                        lambda: {"git_revision": "abc", "written_at": next(stamps), "host": "a CPU, 2 cores"})
    ticks = itertools.count(step=100)  # every reading 100 ticks after the last
    monkeypatch.setattr(provenance, "cpu_ticks", lambda: (next(ticks) // 10, next(ticks)))
    first = StepTimes(tmp_path, "smoke")
    with first.measure("demos"):
        pass
    with pytest.raises(KeyboardInterrupt), first.measure("pretrain"):
        raise KeyboardInterrupt  # the run ends mid-stage
    interrupted = json.loads(first.path.read_text())  # the time an interrupted step ran was spent all the same
    assert interrupted["seconds"] == {"demos": 5.0, "pretrain": 5.0} and interrupted["interrupted"] == ["pretrain"]
    written = first.path.read_bytes()

    resumed = StepTimes(tmp_path, "smoke")
    for step in ("demos", "pretrain"):  # demos is up to date now, pretrain resumes
        with resumed.measure(step):
            pass
    assert first.path.name == "2026-01-01T000000Z.json"
    assert first.path.read_bytes() == written  # a call never rewrites another's record
    assert json.loads(resumed.path.read_text()) == {"git_revision": "abc", "started_at": "2026-01-01T01:00:00+00:00",
                                                    "host": "a CPU, 2 cores",
                                                    "seconds": {"demos": 5.0, "pretrain": 5.0},
                                                    "stolen_percent": {"demos": 10.0, "pretrain": 10.0},
                                                    "interrupted": []}
    assert reproduce.total_seconds(tmp_path) == {"demos": 10.0, "pretrain": 10.0}


def test_a_running_step_is_saved_as_interrupted_until_it_ends(tmp_path):
    """What a call killed without warning leaves behind: the time its running step had run."""
    times = StepTimes(tmp_path, "smoke", save_every=0.01)
    with times.measure("pretrain"):
        for _ in range(1000):  # until the running step's first save
            if times.path.exists() and json.loads(times.path.read_text())["interrupted"] == ["pretrain"]:
                break
            time.sleep(0.01)
        running = json.loads(times.path.read_text())
    assert running["interrupted"] == ["pretrain"] and running["seconds"]["pretrain"] >= 0.0
    ended = json.loads(times.path.read_text())
    assert ended["interrupted"] == [] and ended["seconds"]["pretrain"] >= running["seconds"]["pretrain"]


def test_a_corrupt_record_of_step_times_names_itself(tmp_path):
    from vgmr.errors import InputError

    path = tmp_path / "2026-01-01T000000Z.json"
    path.write_text('{"seconds": {')
    with pytest.raises(InputError, match=rf"{path} is not valid JSON .*; delete it"):
        reproduce.total_seconds(tmp_path)


def test_a_run_folder_is_named_by_the_day_unless_named_and_a_bad_name_stops_before_any_training(tmp_path):
    today = datetime.now(timezone.utc).date().isoformat()
    assert reproduce.run_folder(tmp_path, "smoke") == tmp_path / "smoke" / "runs" / today
    assert reproduce.run_folder(tmp_path, "smoke", "seed1") == tmp_path / "smoke" / "runs" / "seed1"
    from vgmr.cli import main

    for name in ("", "..", "a/b"):
        with pytest.raises(SystemExit, match=f"vgmr reproduce: run name {name!r}; allowed: a folder name"):
            main(["reproduce", "--scale", "smoke", "--results", str(tmp_path), "--run", name])
    assert not (tmp_path / "smoke").exists()


def test_a_run_trains_evaluates_and_plots_in_its_folder_and_ends_beside_the_committed_episodes(tmp_path, monkeypatch,
                                                                                               capsys, episodes):
    monkeypatch.setattr(Pipeline, "run_all", lambda self, measure=None: {})  # nothing to train here
    executed = []
    monkeypatch.setattr(notebooks, "run", lambda names, scale, results, figures=None:
                        executed.append((*names, results, figures)))
    run = tmp_path / "smoke" / "runs" / "first"
    folder = run / "smoke" / "episodes"
    folder.mkdir(parents=True)
    current, stale = folder / "random_none.csv", folder / "mcts_none.csv"
    for path in (current, stale):
        episodes([1, 0]).to_csv(path, index=False)
    # the record the notebooks write at smoke (its short episodes), not the preset's
    record = agent_record("random", "none", CheckpointStore(notebooks.evaluation_config("smoke"), run))
    record_path(current).write_text(json.dumps({"random/none": {"record": record}}))
    committed = tmp_path / "smoke" / "episodes"
    committed.mkdir(parents=True)
    episodes([1, 1]).to_csv(committed / "random_none.csv", index=False)

    root = reproduce.reproduce("smoke", str(tmp_path), "first")
    assert root == run / "smoke"
    assert executed == [(name, str(run), str(root / "figures")) for name in (notebooks.PIPELINE, *notebooks.FIGURES)]
    assert (root / "training.json").exists() and len(list((root / "reproduce").glob("*.json"))) == 1
    assert current.exists() and not stale.exists() and len(list((folder / "stale").glob("*/mcts_none.csv"))) == 1
    assert "  random_none.csv: 2 shared episodes: reproduced 50%, committed 100%" in capsys.readouterr().out
    comparison = json.loads((root / "committed_comparison.json").read_text())
    assert comparison["committed"] == str(committed) and list(comparison["files"]) == ["random_none.csv"]
    assert comparison["files"]["random_none.csv"]["agree"] is True


@pytest.mark.slow
def test_episodes_of_a_retrained_stage_are_set_aside_and_run_anew_from_its_new_weights(trained, tmp_path):
    run = reproduce.run_folder(tmp_path, "smoke", "retrained")
    for part in ("data", "checkpoints"):
        shutil.copytree(trained.root / part, run / "smoke" / part)
    pipeline = Pipeline(load_config("smoke", env__max_steps=6), run)
    seeds, method = experiments.eval_seeds(2), [("bc", "none")]
    experiments.run_methods(pipeline, method, seeds, 1)
    out = experiments.episodes_path(pipeline, "bc", "none")
    before = run_records(out)["bc/none"]["record"]

    Pipeline(load_config("smoke", seed=1), run).run("pretrain")  # the stage bc runs, retrained with another seed
    with pytest.raises(ValueError, match=rf"{out}: .*weights.pretrain"):
        experiments.run_methods(pipeline, method, seeds, 1)  # nothing missing, yet not the episodes of these weights
    (moved,) = set_aside_stale(pipeline.store, out.parent)
    experiments.run_methods(pipeline, method, seeds, 1)

    after = run_records(out)["bc/none"]["record"]
    assert after["weights"]["pretrain"] == pipeline.store.weights_digest("pretrain") != before["weights"]["pretrain"]
    assert file_status(pipeline.store, out) == "current"
    assert run_records(moved)["bc/none"]["record"] == before and len(experiments.read_episodes(moved)) == 2
