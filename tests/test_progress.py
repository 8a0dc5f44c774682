"""Progress bars: redrawn in a terminal or a Jupyter frontend, whole lines in a log."""

import io
import sys

import pytest
from tqdm import std

from vgmr import progress


class Log(io.StringIO):
    """A stream that may say it is a terminal."""

    terminal = False

    def isatty(self):
        return self.terminal


@pytest.fixture
def log(monkeypatch):
    """A log file to pass as a bar's file, with no mode chosen and no least time between two lines."""
    monkeypatch.delenv(progress.MODE_VARIABLE, raising=False)
    monkeypatch.setattr(progress, "LINE_SECONDS", 0.0)
    return Log()


def test_a_log_gets_whole_lines_one_a_tenth_of_the_work_and_the_last(log):
    for _ in progress.LineBar(range(100), desc="eval", file=log):
        pass
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert len(lines) <= 11 and lines[-1].startswith("eval: 100%") and "100/100" in lines[-1]


def test_a_bar_that_is_cleared_in_a_terminal_leaves_its_last_line_in_a_log(log):
    bar = progress.LineBar(total=3, desc="epoch 1", leave=False, file=log)
    bar.update(2)
    bar.close()
    assert "\r" not in log.getvalue() and log.getvalue().splitlines()[-1].startswith("epoch 1:  67%")


def test_a_log_line_waits_for_its_least_time(log, monkeypatch):
    monkeypatch.setattr(progress, "LINE_SECONDS", 3600.0)
    for _ in progress.LineBar(range(1000), desc="fast", file=log):
        pass
    assert len(log.getvalue().splitlines()) == 1  # the closing line only


def test_a_bar_that_redraws_at_every_step_still_prints_few_lines(log, monkeypatch):
    monkeypatch.setattr(progress, "LINE_SECONDS", 3600.0)
    with progress.LineBar(total=50, desc="epoch 1", file=log) as bar:
        for step in range(50):
            bar.update(1)
            bar.set_postfix(loss=f"{1 / (step + 1):.4f}")  # a redraw each step, as the training loop asks
    assert len(log.getvalue().splitlines()) == 1 and "50/50" in log.getvalue()


def test_the_bar_follows_the_terminal_unless_a_mode_is_set(log, monkeypatch):
    monkeypatch.setattr(sys, "stderr", log)  # here: pytest sets its own between a fixture and the test
    assert progress.mode() == "lines" and progress.bar_class() is progress.LineBar
    log.terminal = True
    assert progress.mode() == "bar" and progress.bar_class() is std.tqdm
    monkeypatch.setenv(progress.MODE_VARIABLE, "lines")
    assert progress.mode() == "lines"


def test_outside_a_kernel_there_is_no_jupyter():
    assert not progress.in_jupyter()
