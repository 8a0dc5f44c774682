"""A run folder of `vgmr reproduce`: its stale episode files set aside, its episodes beside the committed ones.

A run folder (`results/<scale>/runs/<name>/`) is a results root of its own: what the run
trains and evaluates lands under `<name>/<scale>/`. Before its notebooks evaluate, every
episode file whose run record is not the one its method would run with now is moved, with its
record, into `episodes/stale/<time>/`, so that its episodes run anew from the models just
trained and nothing already run is lost. At the end each of its files is paired with the
committed file of the same name (`results/<scale>/episodes/`) on their shared episodes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd

from vgmr.evaluation.episode_files import merge_parts, whole_path
from vgmr.evaluation.experiments import read_episodes
from vgmr.evaluation.harness import record_path
from vgmr.evaluation.status import episode_status
from vgmr.evaluation.summary import paired_comparison, wilson_interval
from vgmr.models.store import CheckpointStore
from vgmr.provenance import file_name_time, stamp

STALE = "stale"
"""the folder under `episodes/` that keeps the stale files, one subfolder per setting aside"""


def set_aside_stale(store: CheckpointStore, episodes: Path) -> list[Path]:
    """Move every episode file of `episodes` that is not current (`status.episode_status`), with its
    run record, into `episodes/stale/<time>/`, one line printed per file; the files' new paths.
    The parts of an interrupted split evaluation are merged into their file first (made from them
    when a call was stopped before its first merge), so that they stay or go with it and their
    episodes are not run again."""
    for csv in sorted({whole_path(path) for path in episodes.glob("*.csv")}):
        merge_parts(csv)
    stale = {name: why for name, why in episode_status(store, episodes).items() if why != "current"}
    if not stale:
        return []
    folder = episodes / STALE / file_name_time(stamp()["written_at"])
    folder.mkdir(parents=True, exist_ok=True)
    moved = []
    for name, why in stale.items():
        csv = episodes / name
        for path in (csv, record_path(csv)):
            if path.exists():
                path.rename(folder / path.name)
        print(f"set aside {csv} ({why}) into {folder}: its episodes run anew", flush=True)
        moved.append(folder / name)
    return moved


def agreement(reproduced: pd.DataFrame, committed: pd.DataFrame) -> tuple[dict[str, Any], str]:
    """A reproduced and a committed run of one method on the episodes they share: the success of
    each with its 95 % Wilson interval, the exact McNemar p of their difference, and whether they
    agree (the intervals overlap); as a record and as one line."""
    paired = paired_comparison(reproduced, committed)
    record: dict[str, Any] = {"n_episodes": paired.n_tasks}
    for name, only in (("reproduced", paired.only_first), ("committed", paired.only_second)):
        wins = paired.both + only
        record |= {name: wins / paired.n_tasks, f"{name}_interval": list(wilson_interval(wins, paired.n_tasks)),
                   f"only_{name}": only}
    (low, high), (committed_low, committed_high) = record["reproduced_interval"], record["committed_interval"]
    record |= {"both": paired.both, "neither": paired.neither, "p_value": paired.p_value,
               "agree": low <= committed_high and committed_low <= high}
    verdict = "they agree" if record["agree"] else "they differ"
    line = (f"{paired.describe('reproduced', 'committed')}; 95 % intervals {low:.0%}-{high:.0%} and "
            f"{committed_low:.0%}-{committed_high:.0%}: {verdict}")
    return record, line


def compare_with_committed(episodes: Path, committed: Path) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """Every episode file of `episodes` beside the file of the same name in `committed`: {file name:
    `agreement` record} of the files that share episodes with theirs, and one line for every file."""
    records, lines = {}, []
    for csv in sorted(episodes.glob("*.csv")):
        other = committed / csv.name
        if not other.exists():
            lines.append(f"{csv.name}: no committed file {other}")
            continue
        try:
            records[csv.name], line = agreement(read_episodes(csv), read_episodes(other))
        except ValueError as error:  # no shared episode, or one run twice
            line = f"not paired with {other}: {error}"
        lines.append(f"{csv.name}: {line}")
    return records, lines
