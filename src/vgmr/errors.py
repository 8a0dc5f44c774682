"""Errors a person can fix, and reading and writing files so that every failure names its path.

`InputError` is a `ValueError` whose message names the file or value at fault and what to do;
the entry points (`vgmr`, `make reproduce`, the notebook runner) print it, and any `OSError`, as
one line instead of a traceback (`in_one_line`), and end on a SIGTERM as on Ctrl-C (`Terminated`).
This module imports nothing from vgmr, so that every layer can raise through it.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import select
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


class InputError(ValueError):
    """A file that cannot be read or written, or a value that does not fit: the message names
    the path or the value and what to do about it."""


class Terminated(KeyboardInterrupt):
    """SIGTERM (`kill`, a stopped `make`, a scheduler's time limit), raised where the program is, as Ctrl-C's
    `KeyboardInterrupt` is: the `finally` blocks run, so an interrupted step keeps the time it ran
    (`vgmr.reproduce.StepTimes`) and the same command resumes. The default action would end the process at once."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated(f"signal {signal.Signals(signum).name}")


# What to do about an OSError, by its errno; the default covers the rest.
ADVICE = {
    errno.ENOSPC: "free some disk space and run the same command again (it resumes)",
    errno.EDQUOT: "free some disk quota and run the same command again (it resumes)",
    errno.EACCES: "make it writable (or readable), or pass another --results / --out",
    errno.EPERM: "make it writable (or readable), or pass another --results / --out",
    errno.EROFS: "the file system is read-only: pass another --results / --out on a writable one",
    errno.EISDIR: "a directory is where a file was expected: pass the file's path, or move the directory aside",
    errno.ENOTDIR: "a file is where a directory was expected: move the file aside",
    errno.ENOENT: "check the path",
    errno.EPIPE: "a process it wrote to ended early: see its error above, then run the same command again",
}
DEFAULT_ADVICE = "check that the disk has space and the folder is writable, then run the same command again"


def in_one_line(prog: str, run: Callable[[], int]) -> int:
    """`run()`, with an `InputError` or an `OSError` turned into a one-line exit naming the path. A reader
    of the output that leaves early (`vgmr compare A B | head -1`) ends it quietly, with the status of a
    program that SIGPIPE ended (128 + 13). A SIGTERM ends it as Ctrl-C would, after its `finally` blocks, with one
    line and the status of a program that SIGTERM ended (128 + 15)."""
    before = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        status = run()
        sys.stdout.flush()  # here, not at exit, so that a reader who left ends it below
        return status
    except BrokenPipeError as error:
        if not _stdout_reader_left():  # another pipe broke (a worker's): a failure to report
            raise SystemExit(f"{prog}: {explain(error)}") from None
        # What is still buffered goes to /dev/null: the flush at exit would fail on the pipe again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except Terminated:
        print(f"{prog}: terminated (SIGTERM); the same command resumes", file=sys.stderr, flush=True)
        return 128 + signal.SIGTERM
    except InputError as error:
        raise SystemExit(f"{prog}: {error}") from None
    except OSError as error:  # a read-only folder, a full disk, a directory where a file was expected
        raise SystemExit(f"{prog}: {explain(error)}") from None
    finally:
        if before is not None:  # None: a handler that C code installed, which Python cannot put back
            signal.signal(signal.SIGTERM, before)


def _stdout_reader_left() -> bool:
    """Whether standard output is a pipe whose reader has closed it (poll reports an error on its end)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll (not POSIX), or no file behind sys.stdout
        return False


def explain(error: OSError, path: str | Path | None = None) -> str:
    """One line for `error`: the path (`error.filename`, else `path`), the system's reason, what to do."""
    where = error.filename if error.filename is not None else path
    if error.errno is None and where is None:  # a message of its own (FileNotFoundError("seed file ..."))
        return str(error)
    reason = error.strerror or str(error)
    advice = ADVICE.get(error.errno, DEFAULT_ADVICE)
    return f"{where}: {reason}; {advice}" if where is not None else f"{reason}; {advice}"


@contextlib.contextmanager
def writing(path: str | Path) -> Iterator[None]:
    """Name `path` in an OSError raised while writing it: a write to an open file (a full disk)
    names none, and some libraries (pyarrow) give only a message."""
    try:
        yield
    except OSError as error:
        if error.filename is not None:
            raise
        raise OSError(error.errno, error.strerror or str(error), str(path)) from None


def read_json(path: str | Path, remedy: str) -> Any:
    """The JSON in `path`; an unreadable or corrupt file is an `InputError` naming it and `remedy`."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InputError(f"{path} is not valid JSON ({error}); {remedy}") from None
    except OSError as error:
        raise InputError(explain(error, path)) from None
