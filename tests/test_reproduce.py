"""`make reproduce` keeps the wall time of every step across interrupted and resumed calls."""

import itertools
import json

import pytest

from vgmr import reproduce
from vgmr.reproduce import StepTimes


def test_step_times_survive_an_interruption_and_add_up_over_calls(tmp_path, monkeypatch):
    clock = itertools.count(step=5.0)  # every reading 5 s after the last: each step "takes" 5 s
    monkeypatch.setattr(reproduce.time, "perf_counter", lambda: next(clock))
    stamps = iter(["2026-01-01T00:00:00+00:00", "2026-01-01T01:00:00+00:00"])
    monkeypatch.setattr(reproduce, "stamp", lambda: {"git_revision": "abc", "written_at": next(stamps)})
    first = StepTimes(tmp_path, "smoke")
    with first.measure("demos"):
        pass
    with pytest.raises(KeyboardInterrupt), first.measure("pretrain"):
        raise KeyboardInterrupt  # the run ends mid-stage
    assert json.loads(first.path.read_text())["seconds"] == {"demos": 5.0}  # an unfinished step has no time
    written = first.path.read_bytes()

    resumed = StepTimes(tmp_path, "smoke")
    for step in ("demos", "pretrain"):  # demos is up to date now, pretrain resumes
        with resumed.measure(step):
            pass
    assert first.path.name == "2026-01-01T000000Z.json"
    assert first.path.read_bytes() == written  # a call never rewrites another's record
    assert json.loads(resumed.path.read_text()) == {"git_revision": "abc", "started_at": "2026-01-01T01:00:00+00:00",
                                                    "seconds": {"demos": 5.0, "pretrain": 5.0}}
    assert reproduce.total_seconds(tmp_path) == {"demos": 10.0, "pretrain": 5.0}


def test_a_corrupt_record_of_step_times_names_itself(tmp_path):
    from vgmr.errors import InputError

    path = tmp_path / "2026-01-01T000000Z.json"
    path.write_text('{"seconds": {')
    with pytest.raises(InputError, match=rf"{path} is not valid JSON .*; delete it"):
        reproduce.total_seconds(tmp_path)
