"""A run folder's stale episode files set aside, and its episodes paired with the committed ones."""

import json

import pandas as pd
import pytest

from vgmr.agents.catalogue import agent_record
from vgmr.config import load_config
from vgmr.evaluation.episode_files import part_path
from vgmr.evaluation.harness import record_path
from vgmr.evaluation.run_folder import STALE, agreement, compare_with_committed, set_aside_stale
from vgmr.models.store import CheckpointStore


def test_two_runs_agree_when_their_intervals_overlap_on_the_episodes_they_share(episodes):
    reproduced = episodes([1, 1, 1, 1, 0, 0, 0, 0, 0, 0])
    committed = episodes([1, 1, 0, 0, 1, 0, 0, 0, 0, 0, 1])  # its 11th task is not paired
    record, line = agreement(reproduced, committed)
    assert (record["n_episodes"], record["reproduced"], record["committed"]) == (10, 0.4, 0.3)
    assert (record["only_reproduced"], record["only_committed"], record["both"], record["neither"]) == (2, 1, 2, 5)
    assert record["p_value"] == 1.0 and record["agree"] is True
    assert record["reproduced_interval"] == pytest.approx([0.168, 0.687], abs=1e-3)
    assert line == ("10 shared episodes: reproduced 40%, committed 30% (+10 points); only reproduced solves 2, only "
                    "committed 1, both 2, neither 5; exact McNemar p = 1; 95 % intervals 17%-69% and 11%-60%: "
                    "they agree")

    record, line = agreement(episodes([1] * 10), episodes([0] * 10))
    assert record["agree"] is False and record["p_value"] == pytest.approx(2 / 2 ** 10)
    assert line.endswith("95 % intervals 72%-100% and 0%-28%: they differ")


def test_each_file_of_a_run_is_paired_with_the_committed_file_of_its_name(tmp_path, episodes):
    run, committed = tmp_path / "run", tmp_path / "committed"
    run.mkdir()
    committed.mkdir()
    episodes([1, 0]).to_csv(run / "random_none.csv", index=False)
    episodes([1, 1]).to_csv(committed / "random_none.csv", index=False)
    episodes([1]).to_csv(run / "bc_none.csv", index=False)
    episodes([1], first_seed=5).to_csv(run / "mcts_none.csv", index=False)
    episodes([0]).to_csv(committed / "mcts_none.csv", index=False)

    records, lines = compare_with_committed(run, committed)
    assert list(records) == ["random_none.csv"] and records["random_none.csv"]["committed"] == 1.0
    assert lines[0] == f"bc_none.csv: no committed file {committed / 'bc_none.csv'}"
    assert lines[1].startswith(f"mcts_none.csv: not paired with {committed / 'mcts_none.csv'}: the two runs share "
                               "no (task_seed, config) episode")
    assert lines[2].startswith("random_none.csv: 2 shared episodes: reproduced 50%, committed 100%")


def test_stale_files_and_their_records_are_set_aside_and_current_ones_stay(tmp_path, capsys, episodes):
    store = CheckpointStore(load_config("smoke"), tmp_path, shipped=tmp_path / "shipped")
    folder = tmp_path / "smoke" / "episodes"
    folder.mkdir(parents=True)
    current, stale = folder / "random_none.csv", folder / "mcts_none.csv"
    for path in (current, stale):
        episodes([1]).to_csv(path, index=False)
    record_path(current).write_text(json.dumps({"random/none": {"record": agent_record("random", "none", store)}}))
    record_path(stale).write_text("{}")  # no record of its mcts episodes

    (moved,) = set_aside_stale(store, folder)
    assert moved.parent.parent == folder / STALE and moved.name == "mcts_none.csv"
    assert sorted(p.name for p in moved.parent.iterdir()) == ["mcts_none.csv", "mcts_none.run.json"]
    assert sorted(p.name for p in folder.glob("*.*")) == ["random_none.csv", "random_none.run.json"]
    assert capsys.readouterr().out.startswith(f"set aside {stale} (stale: no usable run record")
    assert set_aside_stale(store, folder) == []  # what is left is current


def test_the_parts_of_a_split_evaluation_stopped_before_its_first_merge_are_kept_as_its_file(
        tmp_path, capsys, episodes):
    store = CheckpointStore(load_config("smoke"), tmp_path, shipped=tmp_path / "shipped")
    folder = tmp_path / "smoke" / "episodes"
    folder.mkdir(parents=True)
    out = folder / "random_none.csv"  # never written: both processes were stopped mid-way
    record_path(out).write_text(json.dumps({"random/none": {"record": agent_record("random", "none", store)}}))
    episodes([1, 0]).to_csv(part_path(out, 0), index=False)
    episodes([1], first_seed=2).to_csv(part_path(out, 1), index=False)

    assert set_aside_stale(store, folder) == [] and capsys.readouterr().out == ""
    assert sorted(p.name for p in folder.iterdir()) == ["random_none.csv", "random_none.run.json"]
    assert sorted(pd.read_csv(out)["task_seed"]) == [0, 1, 2]
