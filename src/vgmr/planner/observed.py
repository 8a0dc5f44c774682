"""What the robot saw its actions do in this episode, and a dynamics model that replays it.

A dynamics model can imagine a blocked insertion succeeding; the camera showed that it changed
nothing. `ObservedTransitions` keeps every (image, action) -> next image of the episode so far,
and `Replaying` answers those pairs from it, asking the model only for the others. Images match
exactly (the renderer is deterministic), so only camera images ever hit: the first step of
every path, and later steps of plans that come back to a board already seen.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from vgmr.models import Proposal
from vgmr.models.dynamics import Dynamics


def image_key(image: np.ndarray) -> bytes:
    """A digest that tells two images apart only when their pixels differ."""
    return hashlib.blake2b(np.ascontiguousarray(image).tobytes(), digest_size=16).digest()


class ObservedTransitions:
    """The episode's transitions, told from the camera images and the actions chosen."""

    def __init__(self):
        self._next: dict[tuple[bytes, str], np.ndarray] = {}
        self._refused: dict[bytes, set[str]] = {}  # per image: the actions after which it stayed
        self._last: tuple[np.ndarray, str] | None = None

    def observe(self, image: np.ndarray, history: list[str]) -> None:
        """`image` followed the last chosen action (an empty history starts a new episode)."""
        if not history:
            self._next, self._refused = {}, {}
        elif self._last is not None and history[-1] == self._last[1]:
            (before, action), key = self._last, image_key(self._last[0])
            self._next[(key, action)] = image.copy()
            if np.array_equal(image, before):
                self._refused.setdefault(key, set()).add(action)
            elif key in self._refused:  # the latest outcome counts, as in `_next` (an action can fail by chance)
                self._refused[key].discard(action)
        self._last = None

    def chose(self, image: np.ndarray, action: str) -> None:
        self._last = (image, action)

    def next_image(self, image: np.ndarray, action: str) -> np.ndarray | None:
        """The image seen after `action` at `image`, or None if it was not tried there."""
        return self._next.get((image_key(image), action))

    def refused(self, image: np.ndarray) -> set[str]:
        """The actions after which `image` stayed as it was: the env refused them."""
        return self._refused.get(image_key(image), set())


class Replaying:
    """`dynamics`, except that transitions already observed are replayed as seen."""

    def __init__(self, dynamics: Dynamics, observed: ObservedTransitions):
        self.dynamics, self.observed = dynamics, observed

    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None, goal_images: np.ndarray | None = None) -> np.ndarray:
        seen = [self.observed.next_image(image, action) for image, action in zip(images, actions)]
        unseen = [i for i, after in enumerate(seen) if after is None]
        out = np.empty_like(images)  # (B, H, W, 3)
        if unseen:
            out[unseen] = self.dynamics.imagine(images[unseen], [actions[i] for i in unseen],
                                                None if states is None else [states[i] for i in unseen],
                                                generator=generator,
                                                goal_images=None if goal_images is None else goal_images[unseen])
        for i, after in enumerate(seen):
            if after is not None:
                out[i] = after
        return out


def without_refused(proposal: Proposal, refused: set[str]) -> Proposal:
    """The proposal's candidates other than the refused actions (all of them if none is left)."""
    kept = [(a, lp) for a, lp in zip(proposal.actions, proposal.log_probs) if a not in refused]
    return Proposal([a for a, _ in kept], [lp for _, lp in kept]) if kept else proposal
