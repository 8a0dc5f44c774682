"""Frozen task-seed splits under `seeds/`: one integer a line."""

from __future__ import annotations

from pathlib import Path

from vgmr.errors import InputError, explain

SEEDS_DIR = Path(__file__).resolve().parents[2] / "seeds"
FORMAT = "one integer seed a line"


def load_seeds(path: str | Path) -> list[int]:
    """The seeds listed in `path` (or in `seeds/<path>.txt` for "train", "eval"); a file that is
    missing, no file, empty, or that lists a seed twice is an error naming it."""
    path = Path(path)
    if not path.exists() and (SEEDS_DIR / f"{path}.txt").exists():
        path = SEEDS_DIR / f"{path}.txt"
    if not path.exists():
        raise FileNotFoundError(f"seed file {path} does not exist; expected {FORMAT}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:  # a directory, unreadable, binary
        reason = explain(error, path) if isinstance(error, OSError) else f"{path}: not text ({error})"
        raise InputError(f"seed file {reason}; expected {FORMAT}") from None
    seeds: dict[int, int] = {}  # seed -> its line
    for number, line in enumerate(text.splitlines(), 1):
        if line.strip():
            try:
                seed = int(line)
            except ValueError:
                seed = -1
            if seed < 0:
                raise InputError(f"{path}:{number}: {line!r} is not a seed; allowed: a non-negative integer")
            if seed in seeds:
                raise InputError(f"{path}:{number}: seed {seed} is listed again (first on line {seeds[seed]}); "
                                 "allowed: each seed once, so that no episode runs twice")
            seeds[seed] = number
    if not seeds:
        raise InputError(f"seed file {path} lists no seeds; expected {FORMAT}")
    return list(seeds)
