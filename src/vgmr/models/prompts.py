"""Prompt templates of the VLM policy and the one function that verbalises Δd.

Four templates, chosen by which fields of a `Context` are set:

- propose (paper x^p): goal image, current image, recent history, the task's colours;
- reflect (paper x^r): adds the candidate plan a_{t:t+H-1} and the verbalised Δd;
- ReflectVLM reflect: adds the plan and the imagined future image I_{t+H} instead of Δd
  (the baseline evaluates the future implicitly, from the picture);
- describe: both images and the colours, answered by `describe_scene` (which pieces are
  off the board, which is in hand, which block, the goal's stacking order). Training data only, like
  LLaVA's caption alignment stage: it grounds a from-scratch vision tower in what the
  action choice needs.

Templates are plain lower-case words and punctuation separated by spaces, so that the
word-level tokenizer (`vgmr.models.tokenizer`) covers every word of them: `prompt_words()`
lists that vocabulary. `IMAGE` marks where an image's tokens go; the policy expands it to
one token per image patch.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from vgmr.env import Expert, State

IMAGE = "<image>"
NONE = "none"
# Largest |Δd| written as a number: H-step plans move the board a few steps at most, and a
# bounded number keeps every feedback string inside the vocabulary.
MAX_FEEDBACK_STEPS = 20

PROPOSE = (
    "goal image : {image} current image : {image} pieces : {colors} . "
    "history : {history} . what is the next action ? answer :"
)
REFLECT = (
    "goal image : {image} current image : {image} pieces : {colors} . "
    "history : {history} . plan : {plan} . feedback : {feedback} . "
    "revise the next action ? answer :"
)
DESCRIBE = "goal image : {image} current image : {image} pieces : {colors} . describe the images ? answer :"
SCENE = "off board : {off_board} . in hand : {held} . blocking : {blocking} . bottom to top : {order}"
SCENE_FIELDS = ("off board", "in hand", "blocking", "bottom to top")
REFLECT_FUTURE = (
    "goal image : {image} current image : {image} pieces : {colors} . "
    "history : {history} . plan : {plan} . future image : {image} "
    "revise the next action ? answer :"
)


@dataclass
class Context:
    """One VLM query. Which template is used follows from which optional fields are set.

    Images are uint8 arrays (H, W, 3). `plan` + `delta_d` select the reflect prompt;
    `plan` + `future_image` the ReflectVLM reflect prompt; neither, the propose prompt.
    """

    goal_image: np.ndarray
    image: np.ndarray
    history: list[str] = field(default_factory=list)
    colors: list[str] = field(default_factory=list)
    plan: list[str] | None = None
    delta_d: float | None = None
    future_image: np.ndarray | None = None
    describe: bool = False
    """ask for `describe_scene` of the images instead of an action (perception training)"""

    @property
    def kind(self) -> str:
        """"propose", "reflect", "reflect_future" (the ReflectVLM baseline) or "describe"."""
        if self.describe:
            if self.plan is not None or self.delta_d is not None or self.future_image is not None:
                raise ValueError("a describe context takes no plan, delta_d or future_image")
            return "describe"
        if self.plan is None:
            if self.delta_d is not None or self.future_image is not None:
                raise ValueError("delta_d and future_image need a plan to reflect on")
            return "propose"
        if (self.delta_d is None) == (self.future_image is None):
            raise ValueError("a reflect context needs exactly one of delta_d (ours) or future_image (ReflectVLM)")
        return "reflect" if self.delta_d is not None else "reflect_future"

    def images(self) -> list[np.ndarray]:
        """The images in the order their placeholders appear in the prompt."""
        extra = [self.future_image] if self.kind == "reflect_future" else []
        return [self.goal_image, self.image, *extra]


def verbalize_feedback(delta_d: float) -> str:
    """Δd = d(s_t) - d(s_{t+H}) as words: positive brings the board closer to the goal.

    Rounded to whole steps, because distances are whole expert steps (training labels from
    the simulator are integers; a critic's estimate is read the same way) and capped at
    MAX_FEEDBACK_STEPS so that every number is in the vocabulary.
    """
    steps = int(min(round(abs(float(delta_d))), MAX_FEEDBACK_STEPS))
    if steps == 0:
        return "the plan does not change the distance to the goal"
    unit = "step" if steps == 1 else "steps"
    direction = "closer to" if delta_d > 0 else "farther from"
    return f"the plan moves the board {steps} {unit} {direction} the goal"


def describe_scene(expert: Expert, state: State) -> str:
    """The describe answer: pieces off the board and blocking pieces (both in the goal's
    bottom-up order), the piece in hand, and the goal's bottom-up order itself."""
    order = expert.goal_order()
    inserted, blockers = state.inserted(), set(expert.blockers(state))
    return SCENE.format(off_board=_join([c for c in order if c not in inserted]), held=state.held or NONE,
                        blocking=_join([c for c in order if c in blockers]), order=_join(order))


def scene_fields(description: str) -> dict[str, str]:
    """A `describe_scene` answer (or a model's attempt at one) as {field: value}, e.g.
    {"off board": "red , blue", "in hand": "none", ...}; malformed parts are skipped."""
    fields = {}
    for part in description.split(" . "):
        name, sep, value = part.partition(" : ")
        if sep:
            fields[name.strip()] = value.strip()
    return fields


def _join(actions: list[str]) -> str:
    return " , ".join(actions) if actions else NONE


def render_prompt(context: Context, history_len: int) -> str:
    """The prompt text of `context`, with one IMAGE placeholder per image.

    Only the last `history_len` actions of the history are shown: older ones are visible
    in the current image, and a bounded prompt keeps the sequence length fixed.
    """
    history = context.history[-history_len:] if history_len > 0 else []
    fields = {"image": IMAGE, "colors": _join(list(context.colors)), "history": _join(history)}
    kind = context.kind
    if kind == "propose":
        return PROPOSE.format(**fields)
    if kind == "describe":
        return DESCRIBE.format(**fields)
    if kind == "reflect":
        return REFLECT.format(plan=_join(context.plan), feedback=verbalize_feedback(context.delta_d), **fields)
    return REFLECT_FUTURE.format(plan=_join(context.plan), **fields)


def prompt_words() -> set[str]:
    """Every word the templates and the feedback can produce (colours and verbs excluded)."""
    words: set[str] = set()
    for template in (PROPOSE, REFLECT, REFLECT_FUTURE, DESCRIBE, SCENE):
        words.update(re.sub(r"\{\w+\}", " ", template).split())
    for delta in range(-MAX_FEEDBACK_STEPS, MAX_FEEDBACK_STEPS + 1):
        words.update(verbalize_feedback(delta).split())
    words.update({NONE, ","})
    return words
