"""Sharded, resumable collection: one parquet shard per `shard_size` tasks and kind.

A stage directory holds `<kind>/shard-00000.parquet, ...`, `params.json` (what the
shards were made with, written first) and `manifest.json` (params, git revision and row
counts, written last). A call whose params match a finished manifest does nothing; one
that finds finished shards of the same params skips them (an interruption loses at most
the shard in progress); different params make every old shard stale, and they are
removed before collecting again. Each task's rows depend only on the params and the task
seed, so a resumed run writes exactly what an uninterrupted one would have.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from vgmr.data.io import DataError, write_shard
from vgmr.errors import read_json
from vgmr.progress import tqdm
from vgmr.provenance import git_revision, write_json_atomic

MANIFEST, PARAMS = "manifest.json", "params.json"

Rows = dict[str, list[dict[str, Any]]]


def load_manifest(stage_dir: str | Path) -> dict[str, Any]:
    """The manifest of a finished stage; DataError naming the file when absent or unreadable."""
    path = Path(stage_dir) / MANIFEST
    if not path.is_file():
        raise DataError(f"{path}: no manifest, so the data in {path.parent} is missing or unfinished; "
                        "run `vgmr collect` (it resumes)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DataError(f"{path}: not valid JSON ({error})") from None


def check_params(stage_dir: str | Path, **expected: Any) -> dict[str, Any]:
    """The manifest of `stage_dir`, after checking that its params agree with `expected`.

    For training stages: e.g. `check_params(dir, image_size=96, level="hard")` stops on
    data collected at another image size, naming the manifest and the field.
    """
    manifest = load_manifest(stage_dir)
    params = manifest.get("params", {})
    for name, value in expected.items():
        if params.get(name) != value:
            raise DataError(f"{Path(stage_dir) / MANIFEST}: {name}={params.get(name)!r}, but this run needs "
                            f"{name}={value!r}; collect the data again with the run's configuration")
    return manifest


def collect_shards(
    out_dir: str | Path,
    params: dict[str, Any],
    seeds: Sequence[int],
    shard_size: int,
    kinds: Sequence[str],
    collect_task: Callable[[int], Rows],
    desc: str,
    max_shards: int | None = None,
) -> dict[str, Any] | None:
    """Collect `collect_task(seed)` for every seed into shards; the manifest, or None if stopped early.

    `max_shards` stops after that many newly written shards (a later call resumes).
    """
    out_dir = Path(out_dir)
    params = json.loads(json.dumps(params))  # tuples -> lists, so equality survives the JSON round trip
    n_shards = -(-len(seeds) // shard_size)
    shards = [{kind: out_dir / kind / f"shard-{index:05d}.parquet" for kind in kinds} for index in range(n_shards)]
    finished = all(path.is_file() for paths in shards for path in paths.values())
    if finished and (out_dir / MANIFEST).is_file() and load_manifest(out_dir).get("params") == params:
        return load_manifest(out_dir)
    _start(out_dir, params)
    start, written = time.perf_counter(), 0
    with tqdm(total=len(seeds), desc=desc, unit="task") as bar:
        for index, paths in enumerate(shards):
            chunk = seeds[index * shard_size:(index + 1) * shard_size]
            if all(path.is_file() for path in paths.values()):
                bar.update(len(chunk))
                continue
            if max_shards is not None and written >= max_shards:
                return None
            rows: Rows = {kind: [] for kind in kinds}
            for seed in chunk:
                for kind, task_rows in collect_task(seed).items():
                    rows[kind].extend(task_rows)
                bar.update(1)
            for kind, path in paths.items():
                write_shard(rows[kind], path, kind)
            written += 1
    counts = {kind: sum(pq.read_metadata(p).num_rows for p in sorted((out_dir / kind).glob("shard-*.parquet")))
              for kind in kinds}
    manifest = {"params": params, "git_revision": git_revision(), "shards": n_shards, "rows": counts,
                "seconds_this_call": round(time.perf_counter() - start, 1)}
    write_json_atomic(out_dir / MANIFEST, manifest)
    return manifest


def _start(out_dir: Path, params: dict[str, Any]) -> None:
    """Write params.json; shards made with other params are stale and go first."""
    path = out_dir / PARAMS
    if path.is_file() and read_json(path, "delete it: collection starts again with fresh shards") == params:
        return
    stale = sorted(out_dir.glob("*/shard-*.parquet"))
    if stale:
        print(f"{out_dir}: {len(stale)} shards were made with other parameters than these; removing them")
    for file in stale:
        file.unlink()
    (out_dir / MANIFEST).unlink(missing_ok=True)
    write_json_atomic(path, params)
