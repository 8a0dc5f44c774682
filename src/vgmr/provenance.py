"""Provenance: every result sits next to the resolved config and git revision that made it."""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]


def git_revision() -> str:
    """The commit of the working tree, with "+dirty" when it has uncommitted changes."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=REPO_ROOT, capture_output=True, text=True, check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return commit + ("+dirty" if dirty else "")


def write_json_atomic(path: str | Path, data: Any) -> None:
    """Write JSON so that a reader sees the old file or the new one, never half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=path.parent, suffix=".tmp", delete=False) as handle:
        json.dump(data, handle, indent=2, sort_keys=True, default=str)
    os.replace(handle.name, path)


def run_info(config: Any, **extra: Any) -> dict[str, Any]:
    """The record saved beside a result: config (a dict or an object with `to_dict`), revision, time."""
    config_dict = config.to_dict() if hasattr(config, "to_dict") else config
    return {"config": config_dict, **stamp(), **extra}


def stamp() -> dict[str, str]:
    """The git revision and the time, for a record that carries its own configuration."""
    return {"git_revision": git_revision(), "written_at": datetime.now(timezone.utc).isoformat(timespec="seconds")}
