"""Beam search over imagined futures (section 3.3): K paths of H imagined steps.

Depth 1 takes the proposal's top-K first actions. At every later depth each path
asks the VLM for its top-W next actions at its imagined image; the K best of the
K x W continuations by cumulative log-probability survive (W = 1 continues every
path greedily). The dynamics imagine all surviving paths of a depth in one batch.

When the caller hands in the true state (simulator dynamics or oracle value),
each path also follows the symbolic states by the rules, which is what the
simulator renders and what the oracle's Δd is measured on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vgmr.env import State, Task
from vgmr.env.rules import next_state
from vgmr.models import Context, Proposal, VLMPolicy
from vgmr.models.dynamics import Dynamics


@dataclass
class ImaginedPath:
    """One candidate plan a_{t:t+H-1} with what the dynamics imagined along it."""

    actions: list[str]
    log_prob: float
    """sum of the VLM's log-probabilities of the plan's actions"""
    images: list[np.ndarray] = field(default_factory=list)
    """imagined I_{t+1} .. I_{t+h}"""
    states: list[State] = field(default_factory=list)
    """s_{t+1} .. s_{t+h} by the rules, when the true state s_t was given"""


def _advance(paths: list[ImaginedPath], parents: list[np.ndarray], parent_states: list[State] | None,
             dynamics: Dynamics, goal_image: np.ndarray, task: Task | None, batched: bool) -> None:
    """Imagine the last action of every path (in one batch); extend images (and states)."""
    actions = [path.actions[-1] for path in paths]
    goals = np.stack([goal_image] * len(paths))  # (K, H, W, 3)
    if batched:
        images = dynamics.imagine(np.stack(parents), actions, states=parent_states, goal_images=goals)  # (K, H, W, 3)
    else:
        images = [dynamics.imagine(parent[None], [action], states=None if parent_states is None else [state],
                                   goal_images=goals[:1])[0]
                  for parent, action, state in zip(parents, actions, parent_states or [None] * len(paths))]
    for path, image in zip(paths, images):
        path.images.append(image)
    if parent_states is not None:
        for path, state, action in zip(paths, parent_states, actions):
            path.states.append(next_state(task, state, action))


def imagine_paths(
    policy: VLMPolicy,
    dynamics: Dynamics,
    context: Context,
    proposal: Proposal,
    num_paths: int,
    beam_width: int,
    horizon: int,
    task: Task | None = None,
    state: State | None = None,
    batched: bool = True,
) -> list[ImaginedPath]:
    """K = min(num_paths, candidates) imagined paths of `horizon` steps from `context`.

    `batched=False` makes one VLM and one dynamics call per path: the same search,
    the baseline the speed benchmark compares batching with.
    """
    paths = [ImaginedPath([a], lp) for a, lp in list(zip(proposal.actions, proposal.log_probs))[:num_paths]]
    states = None if state is None else [state] * len(paths)
    _advance(paths, [context.image] * len(paths), states, dynamics, context.goal_image, task, batched)
    for _ in range(horizon - 1):
        contexts = [
            Context(context.goal_image, path.images[-1], [*context.history, *path.actions], context.colors)
            for path in paths
        ]
        if batched:
            proposals = policy.propose(contexts, width=beam_width)
        else:
            proposals = [policy.propose([c], width=beam_width)[0] for c in contexts]
        candidates = [
            (path.log_prob + lp, i, action)
            for i, (path, prop) in enumerate(zip(paths, proposals))
            for action, lp in zip(prop.actions, prop.log_probs)
        ]
        candidates.sort(key=lambda c: -c[0])  # stable: ties keep the parents' order
        parents = [paths[i] for _, i, _ in candidates[:num_paths]]
        paths = [
            ImaginedPath([*p.actions, action], score, list(p.images), list(p.states))
            for (score, _, action), p in zip(candidates[:num_paths], parents)
        ]
        states = None if state is None else [p.states[-1] for p in paths]
        _advance(paths, [p.images[-1] for p in paths], states, dynamics, context.goal_image, task, batched)
    return paths
