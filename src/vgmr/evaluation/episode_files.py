"""Episode files that survive any interruption: whole rows, one writer at a time, parts merged once.

A row is one line, written with one `os.write` and fsynced before the next episode starts, so a
kill or a full disk leaves whole rows and at most one torn last line. Reading leaves a torn or
unparsable last row out (its episode runs again); the next writer drops it from the file before
it appends, so that no row is ever appended to a torn line. A damaged row before the last one
is no interruption's doing: it is an error naming the line.

A writer holds an exclusive `flock` on the file for as long as it appends, released by the
system when its process dies; `merge_parts` refuses a part file whose writer is still alive,
so that a rerun never merges and deletes rows that are still being written.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import io
import json
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from vgmr.errors import InputError

COLUMNS = (
    "method", "dynamics", "task_seed", "config", "success", "steps", "sec_per_step",
    "reflections", "invalid_actions", "fallbacks", "optimal_steps", "optimal_from_proposal", "revisions",
)
INT_COLUMNS = ("task_seed", "config", "success", "steps", "reflections", "invalid_actions", "fallbacks",
               "optimal_steps", "optimal_from_proposal")

EpisodeKey = tuple[str, str, int, int]


def has_no_episodes(path: Path) -> bool:
    """Missing, or empty: an eval killed before its header reached the disk."""
    return not path.exists() or path.stat().st_size == 0


def read_rows(path: Path) -> list[dict[str, str]]:
    """The whole rows of the episode file at `path` (a torn or unparsable last row left out)."""
    return _scan(path)[0]


def whole_rows(path: Path) -> bytes:
    """The header and whole rows of `path` as they are on the disk, a torn or unparsable last row cut off."""
    end = _scan(path)[1]
    with path.open("rb") as handle:
        return handle.read(end)


def episode_keys(path: Path) -> set[EpisodeKey]:
    """(method, dynamics, task_seed, config) of every whole row of the episode file at `path`."""
    return {episode_key(row) for row in read_rows(path)}


def episode_key(row: dict[str, str]) -> EpisodeKey:
    return row["method"], row["dynamics"], int(row["task_seed"]), int(row["config"])


def _scan(path: Path) -> tuple[list[dict[str, str]], int]:
    """The rows of `path` and the length in bytes of its header and whole rows."""
    data = path.read_bytes() if path.exists() else b""
    lines = data.splitlines(keepends=True)
    if not lines or not lines[0].endswith(b"\n"):
        return [], 0  # no header yet, or a torn one
    header = next(csv.reader([lines[0].decode(errors="replace")]))
    missing = set(COLUMNS) - set(header)
    if missing:
        raise ValueError(f"{path}: not an episode file of this harness; missing columns {sorted(missing)}")
    rows, end = [], len(lines[0])
    for number, line in enumerate(lines[1:], 2):
        row = _parse(header, line)
        if row is None and number == len(lines):
            break  # what an interruption mid-write leaves: dropped, and its episode runs again
        if row is None:
            raise InputError(f"{path}:{number}: a damaged episode row before the last one; delete that line (its "
                             "episode runs again) and run the same command again")
        rows.append(row)
        end += len(line)
    return rows, end


def _parse(header: list[str], line: bytes) -> dict[str, str] | None:
    """The row of a whole line, or None for a torn or unparsable one."""
    if not line.endswith(b"\n"):
        return None
    try:
        fields = next(csv.reader([line.decode()]))
        if len(fields) != len(header):
            return None
        row = dict(zip(header, fields))
        for name in INT_COLUMNS:
            int(row[name])
        float(row["sec_per_step"])
        json.loads(row["revisions"])
    except (ValueError, StopIteration, csv.Error):  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        return None
    return row


@contextlib.contextmanager
def appending(path: Path) -> Iterator[Callable[[dict[str, Any]], None]]:
    """`write(row)` appending whole rows to `path` while holding its lock (header first in an empty
    file); a torn or unparsable last row left by an interruption is dropped before the first write."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        lock(fd, path)
        end = _scan(path)[1]
        if end < os.fstat(fd).st_size:
            print(f"{path}: dropped a torn last row; its episode runs again")
            os.ftruncate(fd, end)

        def write(row: dict[str, Any]) -> None:
            text = _line(row) if os.fstat(fd).st_size else _line(dict(zip(COLUMNS, COLUMNS))) + _line(row)
            write_whole(fd, path, text.encode())

        yield write
    finally:
        os.close(fd)


def _line(row: dict[str, Any]) -> str:
    buffer = io.StringIO()
    csv.DictWriter(buffer, fieldnames=COLUMNS).writerow(row)
    return buffer.getvalue()


def write_whole(fd: int, path: Path, data: bytes) -> None:
    """Append `data` with one write, then fsync; a write cut short (a full disk) is taken back, and the
    error names `path` (`os.write` alone names no file)."""
    size = os.fstat(fd).st_size
    try:
        if os.write(fd, data) != len(data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        os.fsync(fd)
    except OSError as error:
        with contextlib.suppress(OSError):
            os.ftruncate(fd, size)  # the file ends on a whole row again
        raise OSError(error.errno, error.strerror, str(path)) from None


def lock(fd: int, path: Path) -> None:
    """Take `path`'s exclusive lock through `fd`, or stop naming the live process that holds it."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise InputError(f"{path} is being written by another running evaluation{_holder(path)}; wait for it to "
                         "end (or stop it), then run the same command again") from None


def _holder(path: Path) -> str:
    """" (pid N)" of the process holding a flock on `path`, from Linux's /proc/locks; "" elsewhere."""
    inode = str(os.stat(path).st_ino)
    with contextlib.suppress(OSError):
        for line in Path("/proc/locks").read_text().splitlines():
            fields = line.split()
            if len(fields) > 5 and fields[1] == "FLOCK" and fields[5].rsplit(":", 1)[-1] == inode:
                return f" (pid {fields[4]})"
    return ""


def part_path(out: Path, index: int) -> Path:
    """The episode file process `index` of a split evaluation appends to, until `merge_parts`."""
    return out.with_name(f"{out.stem}.part{index}{out.suffix}")


def whole_path(path: Path) -> Path:
    """The episode file that `path` belongs to: `out` for a `part_path(out, index)`, else `path` itself."""
    return path.with_name(re.sub(r"\.part\d+$", "", path.stem) + path.suffix)


def merge_parts(out: Path) -> Path:
    """Append to `out` the episodes of its part files that it lacks, then delete the parts; a part
    that a live process still writes stops the merge. A merge interrupted between appending and
    deleting repeats itself harmlessly."""
    for part in sorted(out.parent.glob(f"{out.stem}.part*{out.suffix}")):
        fd = os.open(part, os.O_RDONLY)
        try:
            lock(fd, part)  # held until the part is gone, so no writer starts on it meanwhile
            rows = read_rows(part)
            if rows:
                have = episode_keys(out)
                with appending(out) as write:
                    for row in rows:
                        if episode_key(row) not in have:
                            write(row)
            part.unlink()
        finally:
            os.close(fd)
    return out
