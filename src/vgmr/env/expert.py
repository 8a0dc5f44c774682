"""The optimal expert and the goal distance d(s, s_g) it defines.

Cost of finishing from a state, with no failures (each term is a lower bound,
and the expert's plan meets their sum, so it is optimal; `tests/env` checks it
against breadth-first search):

- a piece off the board and not in hand: pick up, (reorient if lying), insert;
- an inserted piece with an ancestor off the board (a blocker): it must come
  out and go back: pick up, put down, pick up, insert;
- the piece in hand: (reorient if lying), insert, plus put down and pick up
  again when it cannot go in yet.

Ties between equally good moves are broken by what the images show: blockers
come out from the top down, pieces go in from the bottom up, then left to right.
"""

from __future__ import annotations

from vgmr.env.actions import parse_action
from vgmr.env.rules import State, can_insert, is_success, transition
from vgmr.env.task import Task


class Expert:
    """`act(state)` gives an optimal next action; `distance(state)` the optimal plan length."""

    def __init__(self, task: Task):
        self.task = task
        # Bottom-up, then left to right, then front to back: visible in the goal image.
        self._rank = {
            p.color: (round(p.pose.top(p.kind), 4), p.pose.x, p.pose.y) for p in task.pieces
        }

    def goal_order(self) -> list[str]:
        """The colours bottom-up as the goal image shows them: the order pieces go in."""
        return sorted(self.task.colors, key=self._rank.__getitem__)

    def blockers(self, state: State) -> list[str]:
        """Inserted pieces that must come out because an ancestor is off the board."""
        inserted = state.inserted()
        return [c for c in inserted if self.task.ancestors[c] - inserted]

    def distance(self, state: State) -> int:
        total = 4 * len(self.blockers(state))
        for color, placement in state.placements:
            if placement == "inserted":
                continue
            lying = placement == "lying"
            if color == state.held:
                total += lying + (1 if can_insert(self.task, state, color) is None else 3)
            else:
                total += 2 + lying
        return total

    def act(self, state: State) -> str:
        held = state.held
        if held is not None:
            if can_insert(self.task, state, held) is not None:
                return f"put down {held}"
            return f"reorient {held}" if state.placement(held) == "lying" else f"insert {held}"
        if is_success(state):
            return "done"
        inserted = state.inserted()
        blockers = self.blockers(state)
        if blockers:
            # Only a blocker with nothing inserted above it can come out now.
            free = [c for c in blockers if not self.task.descendants[c] & inserted]
            return f"pick up {max(free, key=self._rank.__getitem__)}"
        ready = [c for c, p in state.placements if p != "inserted" and can_insert(self.task, state, c) is None]
        return f"pick up {min(ready, key=self._rank.__getitem__)}"

    def plan(self, state: State) -> list[str]:
        """The expert's actions from `state` to the assembled board (no failures)."""
        actions = []
        while not is_success(state):
            action = self.act(state)
            state, error = transition(self.task, state, parse_action(action, self.task.colors))
            if error is not None:
                raise RuntimeError(f"the expert chose an invalid action {action!r}: {error}")
            actions.append(action)
        return actions
