"""The git revision a record names: "+dirty" for uncommitted code, not for a run's own outputs or prose;
records rewritten only when their content changes; the host a time was measured on, and what it stole."""

import json
import os
import subprocess

import torch

from vgmr import provenance
from vgmr.provenance import write_record_if_changed


def _git(repo, *args):
    subprocess.run(["git", *args], cwd=repo, check=True, capture_output=True)


def test_rewritten_outputs_and_edited_prose_keep_the_revision_clean_and_code_changes_do_not(tmp_path, monkeypatch):
    repo = tmp_path / "clone"
    (repo / "src").mkdir(parents=True)
    (repo / "results").mkdir()
    (repo / "src" / "code.py").write_text("x = 1\n")
    (repo / "results" / "training.json").write_text("{}\n")
    (repo / "docs").mkdir()
    (repo / "docs" / "page.md").write_text("one\n")
    (repo / "README.md").write_text("one\n")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    monkeypatch.setattr(provenance, "REPO_ROOT", repo)
    assert not provenance.git_revision().endswith("+dirty")
    (repo / "results" / "training.json").write_text('{"stages": {}}\n')  # a run rewrote its record
    assert not provenance.git_revision().endswith("+dirty")
    (repo / "docs" / "page.md").write_text("two\n")  # prose edited during a run
    (repo / "README.md").write_text("two\n")
    assert not provenance.git_revision().endswith("+dirty")
    (repo / "src" / "code.py").write_text("x = 2\n")
    assert provenance.git_revision().endswith("+dirty")


def test_a_record_is_rewritten_only_when_more_than_its_stamp_changed(tmp_path):
    path = tmp_path / "record.json"
    assert write_record_if_changed(path, {"metrics": {"a": 1}, "git_revision": "abc", "written_at": "then"})
    before = path.read_bytes()
    assert not write_record_if_changed(path, {"metrics": {"a": 1}, "git_revision": "def", "written_at": "now",
                                              "host": "another CPU, 2 cores"})
    assert path.read_bytes() == before
    assert write_record_if_changed(path, {"metrics": {"a": 2}, "git_revision": "def", "written_at": "now"})
    assert json.loads(path.read_text())["metrics"] == {"a": 2}
    path.write_text("{not json")
    assert write_record_if_changed(path, {"metrics": {}}) and json.loads(path.read_text()) == {"metrics": {}}


def test_the_records_behind_the_readme_and_the_figures_name_clean_revisions():
    # results/default/episodes and summary.json feed the README's table and every figure
    root = provenance.REPO_ROOT / "results" / "default"
    records = [*sorted((root / "episodes").glob("*.run.json")), root / "summary.json"]
    dirty = [f"{path.name}: {line.strip()}" for path in records for line in path.read_text().splitlines()
             if "+dirty" in line]
    assert dirty == []


def test_a_stamp_names_the_cpu_and_the_cores_the_process_may_use():
    cores = len(os.sched_getaffinity(0))
    assert provenance.stamp()["host"] == provenance.host()
    model, said_cores, units = provenance.host().rsplit(", ", 2)
    assert model and said_cores == f"{cores} cores"
    assert units.startswith(torch.backends.cpu.get_cpu_capability())
    assert units.endswith(" with bfloat16") == provenance.bfloat16_units()


def test_stolen_cpu_time_is_the_share_of_all_ticks_between_two_readings(tmp_path):
    stat = tmp_path / "stat"
    # cpu user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  400 0 100 400 20 0 10 70 0 0\ncpu0 200 0 50 200 10 0 5 35 0 0\n")
    before = provenance.cpu_ticks(stat)
    assert before == (70, 1000)
    stat.write_text("cpu  480 0 130 440 20 0 10 120 0 0\n")  # 200 ticks later, 50 of them stolen
    assert provenance.stolen_percent(before, provenance.cpu_ticks(stat)) == 25.0
    assert provenance.cpu_ticks(tmp_path / "missing") is None
    assert provenance.stolen_percent(before, None) is None and provenance.stolen_percent(before, before) is None
    assert provenance.time_note(2100.4, 12.0) == "2100 s (12 % of the CPU time stolen by the host)"
    assert provenance.time_note(5, None) == "5 s"
