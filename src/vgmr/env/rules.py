"""Symbolic state and the rules of the puzzle; MuJoCo only draws what these decide.

A piece is "inserted", or off the board "upright" or "lying"; at most one
off-board piece is in the hand (`State.held`), keeping its orientation.
Readiness and blocking follow all ancestors and descendants in the dependency
DAG: a piece goes in only when every ancestor is in and no descendant is, and
comes out only when no descendant is in.
"""

from __future__ import annotations

from dataclasses import dataclass

from vgmr.env.actions import DONE, Action, ActionParseError, parse_action
from vgmr.env.task import PLACEMENTS, Task


@dataclass(frozen=True)
class State:
    """Placement of every piece (in task order) and the colour in hand, if any."""

    placements: tuple[tuple[str, str], ...]
    held: str | None = None

    def placement(self, color: str) -> str:
        return dict(self.placements)[color]

    def inserted(self) -> frozenset[str]:
        return frozenset(c for c, p in self.placements if p == "inserted")

    def replace(self, color: str, placement: str, held: str | None) -> State:
        return State(tuple((c, placement if c == color else p) for c, p in self.placements), held)

    def to_dict(self) -> dict:
        return {"pieces": dict(self.placements), "held": self.held}

    @classmethod
    def from_dict(cls, data: dict) -> State:
        if not isinstance(data, dict) or not isinstance(data.get("pieces"), dict):
            raise ValueError("state must be a dict with a 'pieces' dict (colour -> placement) and 'held'")
        for color, placement in data["pieces"].items():
            if placement not in PLACEMENTS:
                raise ValueError(f"state field 'pieces.{color}'={placement!r}; allowed: {', '.join(PLACEMENTS)}")
        held = data.get("held")
        if held is not None and data["pieces"].get(held) not in ("upright", "lying"):
            raise ValueError(f"state field 'held'={held!r} must name a piece that is off the board")
        return cls(tuple(data["pieces"].items()), held)

    @classmethod
    def initial(cls, task: Task) -> State:
        return cls(task.initial, None)


def check_state(task: Task, state: State) -> None:
    """Raise ValueError unless `state` places exactly the task's pieces."""
    colors = [c for c, _ in state.placements]
    if colors != list(task.colors):
        raise ValueError(f"state pieces {colors} do not match the task's pieces {list(task.colors)}")


def can_insert(task: Task, state: State, color: str) -> str | None:
    """Why `color` cannot go in now (None when it can), ignoring the hand."""
    inserted = state.inserted()
    missing = sorted(task.ancestors[color] - inserted)
    if missing:
        return f"{color} must go in after {', '.join(missing)}"
    blocking = sorted(task.descendants[color] & inserted)
    if blocking:
        return f"{', '.join(blocking)} blocks {color}: take it out first"
    return None


def transition(task: Task, state: State, action: Action) -> tuple[State, str | None]:
    """The state after `action`, or the unchanged state and why the action is invalid."""
    color, held = action.color, state.held
    if action.verb == DONE:
        done = len(state.inserted()) == len(task.colors)
        return state, None if done else "done: the board is not assembled yet"
    if color not in task.colors:
        return state, f"{color} is not a piece of this task; pieces: {', '.join(task.colors)}"
    placement = state.placement(color)
    if action.verb == "pick up":
        if held is not None:
            return state, f"pick up {color}: the hand already holds {held}"
        if placement == "inserted":
            blocking = sorted(task.descendants[color] & state.inserted())
            if blocking:
                return state, f"pick up {color}: {', '.join(blocking)} holds it in place"
            return state.replace(color, "upright", color), None
        return State(state.placements, color), None
    if held != color:
        return state, f"{action}: {color} is not in the hand" + (f" ({held} is)" if held else "")
    if action.verb == "put down":
        return State(state.placements, None), None
    if action.verb == "reorient":
        if placement == "upright":
            return state, f"reorient {color}: it is already upright"
        return state.replace(color, "upright", color), None
    # insert
    if placement == "lying":
        return state, f"insert {color}: it is lying down; reorient it first"
    reason = can_insert(task, state, color)
    if reason:
        return state, f"insert {color}: {reason}"
    return state.replace(color, "inserted", None), None


def failed(state: State, action: Action) -> State:
    """The state after a valid `action` that failed: unchanged, but a failed insert drops the piece lying."""
    if action.verb == "insert":
        return state.replace(action.color, "lying", None)
    return state


def is_success(state: State) -> bool:
    return all(p == "inserted" for _, p in state.placements)


def next_state(task: Task, state: State, action: str) -> State:
    """The rules' s' for the action text at ε = 0; malformed or invalid actions change nothing."""
    try:
        return transition(task, state, parse_action(action, task.colors))[0]
    except ActionParseError:
        return state
