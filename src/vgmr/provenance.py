"""Provenance: every result sits next to the resolved config and git revision that made it."""

from __future__ import annotations

import functools
import json
import os
import platform
import subprocess
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from vgmr.errors import writing

REPO_ROOT = Path(__file__).resolve().parents[2]


# What a run writes: changes there are its outputs, not changes to the code that made them.
OUTPUTS = ("results", "figures", "checkpoints")
# Prose (the docs, every Markdown file): editing it during a run changes nothing the run computes.
PROSE = ("docs", "*.md")


def git_revision() -> str:
    """The commit of the working tree, with "+dirty" when its code has uncommitted changes (files
    under `OUTPUTS` do not count: a run that rewrites a committed record stays on its revision;
    nor does `PROSE`)."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
             *(f":!{path}" for path in (*OUTPUTS, *PROSE))],
            cwd=REPO_ROOT, capture_output=True, text=True, check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return commit + ("+dirty" if dirty else "")


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON so that a reader sees the old file or the new one, never half of one; a
    failed write (a full disk) leaves no temporary file and names `path`."""
    path, temporary = Path(path), None
    with writing(path):
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as handle:
                temporary = Path(handle.name)
                json.dump(data, handle, indent=2, sort_keys=True, default=str)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(temporary, path)
        except OSError:
            if temporary is not None:
                temporary.unlink(missing_ok=True)
            raise


STAMP_FIELDS = ("git_revision", "written_at", "host")
"""What `stamp` adds to a record: when, at which revision and on which CPU, not what was measured"""


def write_record_if_changed(path: str | Path, record: dict[str, Any]) -> bool:
    """Write `record` atomically unless `path` already holds it apart from its stamp; whether it
    wrote. A run that reproduces committed results thus leaves the committed files as they are,
    and their stamp keeps saying when the results were made."""
    path = Path(path)
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = None  # unreadable: replaced by the new record
        if isinstance(old, dict) and _without_stamp(old) == _without_stamp(json_values(record)):
            return False
    write_json_atomic(path, record)
    return True


def json_values(value: Any) -> Any:
    """`value` as it reads back from a JSON file (tuples as lists, paths and other objects as strings)."""
    return json.loads(json.dumps(value, default=str))


def _without_stamp(record: dict[str, Any]) -> dict[str, Any]:
    return {key: value for key, value in record.items() if key not in STAMP_FIELDS}


def run_info(config: Any, **extra: Any) -> dict[str, Any]:
    """The record saved beside a result: config (a dict or an object with `to_dict`), revision, time."""
    config_dict = config.to_dict() if hasattr(config, "to_dict") else config
    return {"config": config_dict, **stamp(), **extra}


def stamp() -> dict[str, str]:
    """The git revision, the time and the host, for a record that carries its own configuration."""
    return {"git_revision": git_revision(), "written_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "host": host()}


@functools.cache
def host() -> str:
    """The CPU this process runs on, the cores it may use and the vector units torch's kernels use,
    e.g. "AMD EPYC, 2 cores, AVX2": what a recorded time was measured on. One model name covers
    hosts 3x apart in speed, and the vector units tell them apart."""
    model = platform.processor() or platform.machine() or "unknown CPU"
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        model = next(line.split(":", 1)[1].strip() for line in lines if line.startswith("model name"))
    except (OSError, StopIteration):
        pass  # not Linux: the platform's name for it
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    import torch  # loaded where a record is stamped, not where one is read

    units = torch.backends.cpu.get_cpu_capability() + (" with bfloat16" if bfloat16_units() else "")
    return f"{' '.join(model.split())}, {cores} cores, {units}"


@functools.cache
def bfloat16_units() -> bool:
    """Whether this CPU computes in bfloat16 natively (AVX-512 BF16 or AMX). Without them torch
    emulates bfloat16, and an autocast training step took 11x its float32 time (AVX2 AMD EPYC)."""
    import torch

    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def cpu_ticks(stat: Path = Path("/proc/stat")) -> tuple[int, int] | None:
    """(stolen, all) CPU time of the machine's CPUs since boot, in clock ticks, from the kernel's
    `stat` file; None where there is none (not Linux)."""
    try:
        fields = stat.read_text().splitlines()[0].split()
    except (OSError, IndexError):
        return None
    # cpu user nice system idle iowait irq softirq steal [guest guest_nice]: guest time is inside user
    ticks = [int(value) for value in fields[1:9]]
    return ticks[7], sum(ticks)


def stolen_percent(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of the CPU time between two `cpu_ticks` readings that a virtual machine's
    hypervisor ran other machines on instead (its "steal"); None without both readings. A shared
    host that steals time slows every step beside it, so a recorded time keeps it."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return round(100 * (after[0] - before[0]) / (after[1] - before[1]), 1)


def time_note(seconds: float, stolen: float | None) -> str:
    """A measured time as a log line says it: "2100 s (12 % of the CPU time stolen by the host)"."""
    return f"{seconds:.0f} s" + ("" if stolen is None else f" ({stolen:.0f} % of the CPU time stolen by the host)")


@dataclass
class Measured:
    """What `measured()` saw of a block once it ended: its wall seconds and the share of the CPU
    time the host stole meanwhile (None off Linux); "2100 s (12 % of ...)" as text. `finished` is
    False when the block raised (an interrupted stage, whose time was spent all the same)."""

    seconds: float = 0.0
    stolen_percent: float | None = None
    finished: bool = False

    def __str__(self) -> str:
        return time_note(self.seconds, self.stolen_percent)


@contextmanager
def measured() -> Iterator[Measured]:
    """Time the block inside: the `Measured` it yields is filled when the block ends or raises."""
    result, start, ticks = Measured(), time.perf_counter(), cpu_ticks()
    try:
        yield result
        result.finished = True
    finally:
        result.seconds = round(time.perf_counter() - start, 1)
        result.stolen_percent = stolen_percent(ticks, cpu_ticks())


def file_name_time(written_at: str) -> str:
    """A stamp's time as a file name, without ':' or '+': 2026-01-01T00:00:00+00:00 -> 2026-01-01T000000Z."""
    return written_at.replace(":", "").replace("+0000", "Z")
