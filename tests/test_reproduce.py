"""`make reproduce` keeps the wall time of every step across interrupted and resumed calls."""

import itertools
import json

import pytest

from vgmr import reproduce
from vgmr.reproduce import StepTimes


def test_step_times_survive_an_interruption_and_add_up_over_calls(tmp_path, monkeypatch):
    clock = itertools.count(step=5.0)  # every reading 5 s after the last: each step "takes" 5 s
    monkeypatch.setattr(reproduce.time, "perf_counter", lambda: next(clock))
    path = tmp_path / "reproduce.json"
    first = StepTimes(path, "smoke")
    with first.measure("demos"):
        pass
    with pytest.raises(KeyboardInterrupt), first.measure("pretrain"):
        raise KeyboardInterrupt  # the session ends mid-stage
    record = json.loads(path.read_text())
    assert record["calls"][0]["seconds"] == {"demos": 5.0}  # an unfinished step has no time

    resumed = StepTimes(path, "smoke")
    for step in ("demos", "pretrain"):  # demos is up to date now, pretrain resumes
        with resumed.measure(step):
            pass
    record = json.loads(path.read_text())
    assert [call["seconds"] for call in record["calls"]] == [{"demos": 5.0}, {"demos": 5.0, "pretrain": 5.0}]
    assert all("git_revision" in call for call in record["calls"])
    assert record["total_seconds"] == {"demos": 10.0, "pretrain": 5.0}


def test_a_corrupt_record_of_step_times_names_itself(tmp_path):
    from vgmr.errors import InputError

    path = tmp_path / "reproduce.json"
    path.write_text('{"calls": [')
    with pytest.raises(InputError, match=rf"{path} is not valid JSON .*; delete it"):
        StepTimes(path, "smoke")
