"""Values converted to a declared type: `--set` text, notebook parameters, JSON read back.

`typed(name, value, kind)` returns `value` as `kind` (bool, int, float, str or list[int]) or
raises a `ValueError` naming `name`, the value and the type allowed. Text converts by the
type it is meant for, so `"False"` is the boolean false, not a non-empty (true) string, and
`"1.5"` is no integer. Imports nothing from vgmr: the config module builds on it.
"""

from __future__ import annotations

import math
import numbers
import typing
from typing import Any

TRUE, FALSE = ("true", "yes", "1"), ("false", "no", "0")

ALLOWED = {
    bool: "a boolean (true/false, True/False, 1/0, yes/no)",
    int: "an integer",
    float: "a finite number",
    str: "text",
}
"""how each type is named in an error message"""


def typed(name: str, value: Any, kind: Any) -> Any:
    """`value` as `kind`; a value that does not fit is a ValueError naming `name`, the value and `kind`.

    >>> typed("planner.use_trigger", "False", bool)
    False
    """
    try:
        if typing.get_origin(kind) is list:
            return _to_list(value, typing.get_args(kind)[0])
        return CONVERTERS[kind](value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r}; allowed: {_allowed(kind)}") from None


def _allowed(kind: Any) -> str:
    if typing.get_origin(kind) is list:
        return f"a list of {typing.get_args(kind)[0].__name__}s, e.g. [16, 32] or 16,32"
    return ALLOWED[kind]


def _to_bool(value: Any) -> bool:
    if isinstance(value, (bool, numbers.Integral)) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in TRUE + FALSE:
        return value.strip().lower() in TRUE
    raise ValueError(value)


def _to_int(value: Any) -> int:
    # A bool is an int to Python, but `True` for a count is a mistake, not a 1.
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, str):
        return int(value.strip())  # "1.5" and "abc" raise
    raise TypeError(value)


def _to_float(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, str)):
        raise TypeError(value)
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(value)
    return number


def _to_str(value: Any) -> str:
    if not isinstance(value, str):
        raise TypeError(value)
    return value


def _to_list(value: Any, item: type) -> list:
    if isinstance(value, str):  # "[16, 32]" or "16,32"
        text = value.strip().removeprefix("[").removesuffix("]")
        value = [part for part in text.split(",") if part.strip()]
    if not isinstance(value, (list, tuple)):
        raise TypeError(value)
    return [CONVERTERS[item](part) for part in value]


CONVERTERS = {bool: _to_bool, int: _to_int, float: _to_float, str: _to_str}
