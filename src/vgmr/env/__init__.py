"""The board-assembly environment: tasks, rules, expert, MuJoCo scene and gymnasium env."""

from vgmr.env.actions import COLORS, DONE, VERBS, Action, ActionParseError, all_actions, parse_action
from vgmr.env.assembly_env import AssemblyEnv
from vgmr.env.expert import Expert
from vgmr.env.rules import State
from vgmr.env.task import KINDS, LEVEL_SIZES, PLACEMENTS, Piece, Task, generate_task

__all__ = [
    "COLORS", "DONE", "VERBS", "Action", "ActionParseError", "all_actions", "parse_action",
    "AssemblyEnv", "Expert", "State", "KINDS", "LEVEL_SIZES", "PLACEMENTS", "Piece", "Task",
    "generate_task",
]
