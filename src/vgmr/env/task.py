"""Tasks: a board of interlocking pieces plus one initial configuration, as plain data.

A `Task` is what `generate_task(seed, level, config)` returns and what
`Task.from_dict` reads back from JSON, so a task can also be written by hand.
The dependency DAG is authoritative for the rules; piece poses only place the
bodies for rendering (a hand-written task without poses gets a default layout).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np

from vgmr.env.actions import COLORS
from vgmr.env.layout import Pose, default_poses, generate_board

KINDS = ("beam", "nail", "peg")
PLACEMENTS = ("inserted", "upright", "lying")
LEVEL_SIZES = {"medium": (2, 4), "hard": (5, 8)}


@dataclass(frozen=True)
class Piece:
    """One piece: its colour (its name in actions), kind, and goal pose on the board."""

    color: str
    kind: str
    pose: Pose

    def to_dict(self) -> dict:
        return {"color": self.color, "kind": self.kind, "pose": self.pose.to_dict()}


@dataclass(frozen=True)
class Task:
    """A board (pieces, dependencies) and its initial configuration.

    `dependencies` holds `(before, after)` colour pairs: `after` can only go in
    once `before` is in, and an inserted `after` blocks inserting or removing
    `before`. `initial` maps every colour to "inserted", "upright" or "lying".
    """

    seed: int | None
    level: str
    config: int | None
    pieces: tuple[Piece, ...]
    dependencies: tuple[tuple[str, str], ...]
    initial: tuple[tuple[str, str], ...]
    table_slots: tuple[str, ...] = field(default=())
    """colours in the order of their resting places on the table, left to right"""

    @property
    def colors(self) -> tuple[str, ...]:
        return tuple(piece.color for piece in self.pieces)

    def piece(self, color: str) -> Piece:
        return self._by_color[color]

    @cached_property
    def _by_color(self) -> dict[str, Piece]:
        return {piece.color: piece for piece in self.pieces}

    @cached_property
    def ancestors(self) -> dict[str, frozenset[str]]:
        """Every piece that must be in before each piece (transitive, not only direct)."""
        parents: dict[str, set[str]] = {c: set() for c in self.colors}
        for before, after in self.dependencies:
            parents[after].add(before)
        closure: dict[str, frozenset[str]] = {}
        pending = list(self.colors)
        while pending:  # Kahn-style: settle a piece once all its parents are settled
            ready = [c for c in pending if parents[c] <= closure.keys()]
            if not ready:
                raise ValueError(f"task field 'dependencies' has a cycle through {', '.join(pending)}")
            for color in ready:
                closure[color] = frozenset(parents[color].union(*(closure[p] for p in parents[color])))
                pending.remove(color)
        return closure

    @cached_property
    def descendants(self) -> dict[str, frozenset[str]]:
        """Every piece that must go in after each piece (transitive)."""
        return {
            color: frozenset(c for c in self.colors if color in self.ancestors[c])
            for color in self.colors
        }

    def to_dict(self) -> dict:
        return {
            "seed": self.seed,
            "level": self.level,
            "config": self.config,
            "pieces": [piece.to_dict() for piece in self.pieces],
            "dependencies": [list(edge) for edge in self.dependencies],
            "initial": dict(self.initial),
            "table_slots": list(self.table_slots),
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict) -> Task:
        """Read a task dict; a malformed one raises ValueError naming the bad field."""
        return _task_from_dict(data)

    @classmethod
    def from_json(cls, text: str) -> Task:
        return cls.from_dict(json.loads(text))


def generate_task(seed: int, level: str = "hard", config: int = 0) -> Task:
    """The board of (`seed`, `level`) in initial configuration `config`; deterministic.

    The board comes from `seed` alone, so configurations 0, 1, ... of one seed
    share the board and differ in which pieces start off it and how they lie.
    """
    if level not in LEVEL_SIZES:
        raise ValueError(f"unknown level {level!r}; allowed: {', '.join(LEVEL_SIZES)}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r}; allowed: a non-negative integer")
    if not isinstance(config, (int, np.integer)) or config < 0:
        raise ValueError(f"config={config!r}; allowed: a non-negative integer")
    level_id = tuple(LEVEL_SIZES).index(level)
    board_rng = np.random.default_rng([int(seed), level_id])
    low, high = LEVEL_SIZES[level]
    n_pieces = int(board_rng.integers(low, high + 1))
    colors = [str(c) for c in board_rng.permutation(COLORS)[:n_pieces]]
    kinds, poses, dependencies = generate_board(board_rng, colors)
    pieces = tuple(Piece(c, k, p) for c, k, p in zip(colors, kinds, poses))

    config_rng = np.random.default_rng([int(seed), level_id, 1 + int(config)])
    initial = _initial_configuration(config_rng, colors)
    table_slots = tuple(str(c) for c in config_rng.permutation(colors))
    return Task(int(seed), level, int(config), pieces, tuple(dependencies), initial, table_slots)


def _initial_configuration(rng: np.random.Generator, colors: list[str]) -> tuple[tuple[str, str], ...]:
    """A non-empty random subset goes back to the table, about half of it lying down."""
    n_off = int(rng.integers(1, len(colors) + 1))
    off = set(rng.choice(colors, size=n_off, replace=False).tolist())
    return tuple(
        (c, ("lying" if rng.random() < 0.5 else "upright") if c in off else "inserted") for c in colors
    )


def _task_from_dict(data: dict) -> Task:
    if not isinstance(data, dict):
        raise ValueError(f"task must be a dict, got {type(data).__name__}")
    pieces_data = _field(data, "pieces", list)
    if not pieces_data:
        raise ValueError("task field 'pieces' is empty; a task needs at least one piece")
    colors, kinds = [], []
    for i, piece in enumerate(pieces_data):
        if not isinstance(piece, dict):
            raise ValueError(f"task field 'pieces[{i}]' must be a dict with 'color' and 'kind'")
        color, kind = piece.get("color"), piece.get("kind")
        if color not in COLORS:
            raise ValueError(f"task field 'pieces[{i}].color'={color!r}; allowed: {', '.join(COLORS)}")
        if color in colors:
            raise ValueError(f"task field 'pieces[{i}].color'={color!r} is used twice; colours must be unique")
        if kind not in KINDS:
            raise ValueError(f"task field 'pieces[{i}].kind'={kind!r}; allowed: {', '.join(KINDS)}")
        colors.append(color)
        kinds.append(kind)
    dependencies = _read_dependencies(_field(data, "dependencies", list), colors)
    initial = _read_initial(_field(data, "initial", dict), colors)
    poses = _read_poses(pieces_data, kinds, colors, dependencies)
    slots = data.get("table_slots") or list(colors)
    if sorted(slots) != sorted(colors):
        raise ValueError(f"task field 'table_slots'={slots!r} must list each piece colour exactly once")
    level = data.get("level", "hard")
    if level not in LEVEL_SIZES:
        raise ValueError(f"task field 'level'={level!r}; allowed: {', '.join(LEVEL_SIZES)}")
    for name in ("seed", "config"):
        value = data.get(name)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            raise ValueError(f"task field {name!r}={value!r}; allowed: a non-negative integer, or null")
    task = Task(
        data.get("seed"), level, data.get("config"),
        tuple(Piece(c, k, p) for c, k, p in zip(colors, kinds, poses)),
        tuple(dependencies), tuple((c, initial[c]) for c in colors), tuple(slots),
    )
    _ = task.ancestors  # computed now for its check: it raises on a cycle, naming the pieces on it
    return task


def _field(data: dict, name: str, kind: type):
    if name not in data:
        raise ValueError(f"task field {name!r} is missing")
    if not isinstance(data[name], kind):
        raise ValueError(f"task field {name!r} must be a {kind.__name__}, got {type(data[name]).__name__}")
    return data[name]


def _read_dependencies(edges: list, colors: list[str]) -> list[tuple[str, str]]:
    result = []
    for i, edge in enumerate(edges):
        if not (isinstance(edge, (list, tuple)) and len(edge) == 2 and all(c in colors for c in edge)):
            raise ValueError(
                f"task field 'dependencies[{i}]'={edge!r} must be [before_color, after_color] "
                f"with colours of the task's pieces ({', '.join(colors)})"
            )
        if edge[0] == edge[1]:
            raise ValueError(f"task field 'dependencies[{i}]'={edge!r} links a piece to itself")
        result.append((edge[0], edge[1]))
    return result


def _read_initial(initial: dict, colors: list[str]) -> dict[str, str]:
    for color, placement in initial.items():
        if color not in colors:
            raise ValueError(f"task field 'initial' names {color!r}, which is not a piece of the task")
        if placement not in PLACEMENTS:
            raise ValueError(f"task field 'initial.{color}'={placement!r}; allowed: {', '.join(PLACEMENTS)}")
    missing = [c for c in colors if c not in initial]
    if missing:
        raise ValueError(f"task field 'initial' lacks {', '.join(missing)}; every piece needs a placement")
    return initial


def _read_poses(pieces_data, kinds, colors, dependencies) -> list[Pose]:
    given = [piece.get("pose") for piece in pieces_data]
    if all(pose is None for pose in given):
        return default_poses(kinds, colors, dependencies)
    if any(pose is None for pose in given):
        raise ValueError("task field 'pieces[].pose' must be given for every piece or for none")
    poses = []
    for i, pose in enumerate(given):
        try:
            poses.append(Pose.from_dict(pose))
        except (TypeError, KeyError, ValueError) as error:
            raise ValueError(f"task field 'pieces[{i}].pose' is malformed: {error}") from None
        # NaN or inf would reach MuJoCo, which fails far from the task that carried it
        bad = {k: v for k, v in asdict(poses[-1]).items() if k != "axis" and not math.isfinite(v)}
        if bad:
            raise ValueError(f"task field 'pieces[{i}].pose' has {bad}; allowed: finite numbers")
    return poses



