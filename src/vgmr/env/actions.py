"""The text action language: `pick up C`, `put down C`, `reorient C`, `insert C`, `done`.

Parsing is strict (one verb, one known colour, nothing else) so that a malformed
model output is recognisably malformed rather than silently repaired.
"""

from __future__ import annotations

from dataclasses import dataclass

# Piece colours, in palette order; each is one word so that actions stay
# "verb colour" and a word-level tokenizer covers them.
COLORS: tuple[str, ...] = (
    "red", "orange", "yellow", "green", "cyan", "blue", "purple", "pink", "brown", "white",
)

VERBS: tuple[str, ...] = ("pick up", "put down", "reorient", "insert")
DONE = "done"


@dataclass(frozen=True)
class Action:
    """A parsed action: `verb` is one of VERBS or "done"; `color` is None for done."""

    verb: str
    color: str | None = None

    def __str__(self) -> str:
        return self.verb if self.color is None else f"{self.verb} {self.color}"


class ActionParseError(ValueError):
    """The text is not a well-formed action; the message says what is wrong."""


def parse_action(text: str, colors: tuple[str, ...] | list[str] = COLORS) -> Action:
    """Parse `text` into an Action whose colour is one of `colors`.

    Whitespace and case are normalised; anything else that deviates from the grammar
    raises ActionParseError naming the problem and the allowed forms.
    """
    if not isinstance(text, str):
        raise ActionParseError(f"action must be a string, got {type(text).__name__}")
    words = text.strip().lower().split()
    if words == [DONE]:
        return Action(DONE)
    for verb in VERBS:
        verb_words = verb.split()
        if words[: len(verb_words)] == verb_words:
            rest = words[len(verb_words):]
            if len(rest) != 1:
                raise ActionParseError(
                    f"{text!r}: {verb!r} takes exactly one colour, got {len(rest)} words after it"
                )
            if rest[0] not in colors:
                raise ActionParseError(
                    f"{text!r}: unknown colour {rest[0]!r}; allowed: {', '.join(colors)}"
                )
            return Action(verb, rest[0])
    raise ActionParseError(
        f"{text!r} is not an action; allowed: {', '.join(v + ' <colour>' for v in VERBS)}, or {DONE!r}"
    )


def all_actions(colors: tuple[str, ...] | list[str]) -> list[str]:
    """Every well-formed action over `colors`, verbs in VERBS order, then done."""
    return [f"{verb} {color}" for verb in VERBS for color in colors] + [DONE]
