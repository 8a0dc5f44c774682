"""Frozen task-seed splits under `seeds/`: one integer a line."""

from __future__ import annotations

from pathlib import Path

SEEDS_DIR = Path(__file__).resolve().parents[2] / "seeds"


def load_seeds(path: str | Path) -> list[int]:
    """The seeds listed in `path` (or in `seeds/<path>.txt` for "train", "eval")."""
    path = Path(path)
    if not path.exists() and (SEEDS_DIR / f"{path}.txt").exists():
        path = SEEDS_DIR / f"{path}.txt"
    if not path.exists():
        raise FileNotFoundError(f"seed file {path} does not exist; expected one integer seed a line")
    seeds = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                seeds.append(int(line))
            except ValueError:
                raise ValueError(f"{path}:{number}: {line!r} is not an integer seed") from None
    return seeds
