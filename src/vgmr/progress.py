"""Progress bars that fit where they print: `from vgmr.progress import tqdm` in place of tqdm's.

- a terminal: tqdm's bar, redrawn in place;
- a Jupyter kernel: the widget bar where `ipywidgets` is installed, else tqdm's text bar (the
  frontend redraws it in place; tqdm.auto would warn "IProgress not found" instead);
- anything else (a log file, CI, a pipe, a notebook executed by papermill): whole lines, one
  when a tenth more of the work is done and at least `LINE_SECONDS` after the last, and one at
  the end, so that a log holds no carriage-return frames and reads in a few lines per bar.

`VGMR_PROGRESS=bar` or `=lines` picks one of the two against the guess (`vgmr notebook` sets
`lines` in its kernels: an executed copy keeps every frame a text bar draws).
`settle_library_bars` (run when `vgmr` is imported) does the same for the bars of the libraries
underneath.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import time
import warnings
from typing import Any

from tqdm import std

LINE_SECONDS = 10.0
"""the least time between two lines of a bar in a log"""
LINE_FRACTION = 0.1
"""the share of the work between two lines of a bar in a log (of a bar with a known total)"""
MODE_VARIABLE = "VGMR_PROGRESS"


def in_jupyter() -> bool:
    """Whether this process is a Jupyter kernel (whose frontend draws bars and inline figures)."""
    ipython = sys.modules.get("IPython")  # never imported here: a process without it is no kernel
    shell = ipython.get_ipython() if ipython is not None else None
    return type(shell).__name__ == "ZMQInteractiveShell"


def mode() -> str:
    """"bar" where output is redrawn in place (a terminal, a live Jupyter frontend), else "lines"."""
    chosen = os.environ.get(MODE_VARIABLE, "").strip().lower()
    if chosen in ("bar", "lines"):
        return chosen
    stream = sys.stderr
    return "bar" if in_jupyter() or (stream is not None and stream.isatty()) else "lines"


class LineBar(std.tqdm):
    """A tqdm bar that prints whole lines: one when a tenth more of the work is done and at least
    `LINE_SECONDS` after the last line (or the start), and its last state when it is done or
    closed; the start (0 done) is not printed."""

    monitor_interval = 0  # no monitor thread: its forced redraws would print between the tenths

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("mininterval", LINE_SECONDS)
        self._printed, self._printed_at = 0, time.monotonic()  # `n` at the last line, and when
        super().__init__(*args, **kwargs)

    def display(self, msg: str | None = None, pos: int | None = None) -> bool:
        # tqdm calls this on updates and on every `set_postfix` too, so both limits are checked here
        if msg == "":  # tqdm clearing a bar with leave=False: a log keeps what it printed
            return False
        step = LINE_FRACTION * self.total if self.total else 0
        due = self.n - self._printed >= step and time.monotonic() - self._printed_at >= LINE_SECONDS
        if self.n and self.n != self._printed and (due or self.n == self.total):
            self._line()
        return True

    def close(self) -> None:
        if not self.disable and self.n and self.n != self._printed:
            self._line()
        self.leave = False  # tqdm's own close would redraw the bar and end it with a newline
        super().close()

    def _line(self) -> None:
        self._printed, self._printed_at = self.n, time.monotonic()
        self.fp.write(f"{self}\n")
        self.fp.flush()


def bar_class() -> type[std.tqdm]:
    """The tqdm class that fits the frontend (see the module's docstring)."""
    if mode() == "lines":
        return LineBar
    if in_jupyter() and importlib.util.find_spec("ipywidgets") is not None:
        from tqdm.notebook import tqdm as widget_bar

        return widget_bar
    return std.tqdm


def tqdm(*args: Any, **kwargs: Any) -> std.tqdm:
    """A progress bar of the class that fits the frontend, with tqdm's arguments."""
    return bar_class()(*args, **kwargs)


def settle_library_bars() -> None:
    """Quiet the libraries' own bars: no "IProgress not found" warning where a library imports
    tqdm.auto in a kernel without ipywidgets (its text bar is the fallback wanted there), and no
    Hugging Face bar at every model load where bars would go to a log (huggingface_hub reads
    the variable when it is imported, as it is after `vgmr`)."""
    warnings.filterwarnings("ignore", message="IProgress not found", category=std.TqdmWarning)
    if mode() == "lines":
        os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
