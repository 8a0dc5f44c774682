"""The value-guided multi-path reflection agent (section 3.5) and its ablations.

Per step: propose -> trigger (exit early when confident) -> beam search over
imagined futures -> Δd per path (critic, or the simulator's truth for "oracle
value") -> K reflect contexts with the verbalised Δd -> one action, by
aggregated decoding (eqs. 3-4), Best-of-N by probability score, or majority vote.
Single-path reflection is K = 1; the beam-width sweep varies W.

`obs` may carry "task" and "state" (the simulator's truth): they are read only by
simulator dynamics and the oracle value, never by the VLM, the critic or the trigger.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Container
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from vgmr.agents.base import RemembersEpisode
from vgmr.agents.timing import timed
from vgmr.config import PlannerConfig
from vgmr.env import ActionParseError, Expert, all_actions, parse_action
from vgmr.models import Context, Critic, Proposal, Trigger, VLMPolicy
from vgmr.models.dynamics import Dynamics, SimDynamics
from vgmr.planner.decoding import aggregate, decode_aggregated, decode_aggregated_unbatched
from vgmr.planner.observed import ObservedTransitions, Replaying, without_refused
from vgmr.planner.search import ImaginedPath, imagine_paths


@dataclass
class StepExplanation:
    """What one reflecting step saw and decided (`ValueGuidedAgent.explain`)."""

    proposed: str
    action: str
    paths: list[ImaginedPath]
    """the K imagined paths, with their imagined frames"""
    advantages: np.ndarray
    """(K,) Δd of each path, as the reflect prompts read it"""
    tokens: list[str]
    """the T tokens an answer may start with"""
    path_probs: np.ndarray
    """(K, T) the first answer token's distribution under each reflect context"""
    aggregated: np.ndarray
    """(T,) the same after aggregation"""


class Reflection(NamedTuple):
    """One reflection: the action taken and the answer decoded (they differ when the decoded
    answer was refused), the K paths searched, their Δd (K,) and the K reflect contexts."""

    action: str
    decoded: str
    paths: list[ImaginedPath]
    advantages: np.ndarray
    contexts: list[Context]


class ValueGuidedAgent(RemembersEpisode):
    """`act(obs, history) -> (action, info)`; info records every stage and its wall time."""

    def __init__(self, policy: VLMPolicy, dynamics: Dynamics, config: PlannerConfig,
                 critic: Critic | None = None, trigger: Trigger | None = None):
        if config.value == "critic" and critic is None:
            raise ValueError("planner.value='critic' needs a trained critic (or use value='oracle')")
        if config.use_trigger and trigger is None:
            raise ValueError("planner.use_trigger needs a trained trigger (or set use_trigger=False)")
        self.policy, self.dynamics, self.config = policy, dynamics, config
        self.continuation_policy = policy
        """the policy that continues the paths at their imagined images (the search's later depths); the
        proposing one, which `experiments/search_parts` swaps for one trained on imagined images"""
        self.critic, self.trigger = critic, trigger
        self.needs_state = config.value == "oracle" or isinstance(dynamics, SimDynamics)
        self.observed = ObservedTransitions()

    def _act(self, obs: dict[str, Any], history: list[str]) -> tuple[str, dict[str, Any]]:
        seconds: dict[str, float] = {}
        context = Context(obs["goal_image"], obs["image"], list(history), list(obs["colors"]))
        with timed(seconds, "propose"):
            proposed, proposal, refused, log_probs = self._propose(obs, context)
        info: dict[str, Any] = {"proposed": proposed, "reflected": False, "seconds": seconds}
        # Never confident (`never_confident_when_refused_or_tried`): a refused proposal, nor, when replaying,
        # one the episode already tried at this very image (it came back here, so reflection should see
        # what that action did).
        tried = self.config.replay_observed and self.observed.next_image(obs["image"], proposed) is not None
        never_confident = "refused" if proposed in refused else "tried" if tried else None
        if not self.config.never_confident_when_refused_or_tried:
            never_confident = None
        if self.config.use_trigger and never_confident:
            info["never_confident"] = never_confident
        elif self.config.use_trigger:
            with timed(seconds, "trigger"):
                reads = self.trigger.reads_hidden
                hidden = self.policy.hidden_state([context], [proposed]) if reads else None  # (1, D)
                confidence = float(self.trigger.predict(self.trigger.features(hidden, [log_probs]))[0])
            info["confidence"] = confidence
            if confidence >= self.trigger.config.threshold:
                return self._finish(proposed, info, obs)
        reflection = self._reflect(obs, context, proposal, refused, seconds)
        if reflection.action != reflection.decoded:
            info["avoided"] = reflection.decoded
        info.update(reflected=True, plans=[p.actions for p in reflection.paths],
                    advantages=[float(a) for a in reflection.advantages])
        return self._finish(reflection.action, info, obs)

    def _propose(self, obs: dict[str, Any], context: Context) -> tuple[str, Proposal, set[str], list[float]]:
        """The policy's top proposal, its candidates without the actions this image refused
        (`avoid_refused`: no path starts with one), those refused actions, and the log-probabilities of
        all the candidates, best first (what the trigger's confidence inputs read)."""
        width = max(self.config.num_paths, self.config.beam_width)
        refused = self.observed.refused(obs["image"]) if self.config.avoid_refused else set()
        proposal = self.policy.propose([context], width=width)[0]
        kept = without_refused(proposal, refused) if refused else proposal
        return proposal.actions[0], kept, refused, proposal.log_probs

    def _reflect(self, obs: dict[str, Any], context: Context, proposal: Proposal, refused: set[str],
                 seconds: dict[str, float]) -> Reflection:
        """Search from the proposal's candidates, then decode the K reflect contexts together."""
        return self.reflect_on(obs, context, self.search(obs, context, proposal, seconds), refused, seconds)

    def reflect_on(self, obs: dict[str, Any], context: Context, paths: list[ImaginedPath],
                   refused: Container[str] = frozenset(), seconds: dict[str, float] | None = None) -> Reflection:
        """Value the imagined `paths` and decode their K reflect contexts together: a reflection after
        its search, so that several values can reflect on one search (`vgmr.evaluation.imagination`)."""
        seconds = {} if seconds is None else seconds
        with timed(seconds, "critic"):
            advantages = self.advantages(obs, paths)
        reflect = [
            Context(context.goal_image, context.image, context.history, context.colors,
                    plan=path.actions, delta_d=float(adv))
            for path, adv in zip(paths, advantages)
        ]
        with timed(seconds, "decode"):
            decoded = self._decide(reflect, advantages)
        # A refused answer starts no path: take the best path's first action instead.
        action = paths[int(np.argmax(advantages))].actions[0] if decoded in refused else decoded
        return Reflection(action, decoded, paths, advantages, reflect)

    def explain(self, obs: dict[str, Any], history: list[str]) -> StepExplanation:
        """One reflecting step (the trigger aside), with what led to its action: the imagined
        paths and their Δd, and the first answer token's distribution under each reflect
        context and after aggregation (eqs. 3-4). It observes `obs` as `act` does, so that
        the memory of the episode (refused actions avoided, seen transitions replayed) is the
        one `act` would read, and chooses nothing: an `act` at `obs` may follow."""
        self.observed.observe(obs["image"], history)
        context = Context(obs["goal_image"], obs["image"], list(history), list(obs["colors"]))
        proposed, proposal, refused, _ = self._propose(obs, context)
        reflection = self._reflect(obs, context, proposal, refused, {})
        paths, advantages, reflect = reflection.paths, reflection.advantages, reflection.contexts
        action = self._finish(reflection.action, {"proposed": proposed}, obs)[0]
        cfg, allowed = self.config, self.policy.allowed_next_tokens(context.colors, [])
        logits = self.policy.next_token_logits(reflect, [[] for _ in reflect])  # (K, V)
        masked = torch.full_like(logits, -torch.inf)  # (K, V)
        masked[:, allowed] = logits[:, allowed]
        aggregated = aggregate(masked, torch.as_tensor(advantages), min(cfg.n_base, len(reflect)), cfg.sigma,
                               cfg.alpha1, cfg.alpha2, cfg.gamma, cfg.tie_margin, cfg.plausibility)  # (V,)
        return StepExplanation(
            proposed=proposed, action=action, paths=paths, advantages=advantages,
            tokens=self.policy.tokenizer.convert_ids_to_tokens(allowed),
            path_probs=torch.softmax(masked, dim=-1)[:, allowed].numpy(), aggregated=aggregated[allowed].numpy())

    def search(self, obs: dict[str, Any], context: Context, proposal: Proposal,
               seconds: dict[str, float] | None = None) -> list[ImaginedPath]:
        """The K paths imagined from the proposal's candidates by the agent's dynamics (the episode's
        observed transitions replayed, with `replay_observed`)."""
        task, state = (obs.get("task"), obs.get("state")) if self.needs_state else (None, None)
        if self.needs_state and (task is None or state is None):
            raise ValueError("simulator dynamics and the oracle value need obs['task'] and obs['state']")
        if isinstance(self.dynamics, SimDynamics):
            self.dynamics.bind(task)
        dynamics = Replaying(self.dynamics, self.observed) if self.config.replay_observed else self.dynamics
        with timed({} if seconds is None else seconds, "imagine"):
            return imagine_paths(self.continuation_policy, dynamics, context, proposal, self.config.num_paths,
                                 self.config.beam_width, self.config.horizon, task, state, self.config.batched)

    def advantages(self, obs: dict[str, Any], paths: list[ImaginedPath]) -> np.ndarray:
        """Δd of each path: the critic's estimate, or d(s_t) - d(s_{t+H}) from the simulator.

        The critic's estimate is clipped to [-H, H], the range of true H-step advantages (an
        action moves the distance by one step at most), so that the feedback the policy reads
        stays within what it was trained on."""
        if self.config.value == "oracle":
            expert = Expert(obs["task"])
            start = expert.distance(obs["state"])
            return np.array([start - expert.distance(path.states[-1]) for path in paths], dtype=np.float64)
        k = len(paths)
        with torch.no_grad():
            estimate = self.critic(np.stack([obs["image"]] * k), np.stack([p.images[-1] for p in paths]),
                                   np.stack([obs["goal_image"]] * k), [p.actions for p in paths])  # (K,)
        horizon = self.config.horizon
        return estimate.double().clamp(-horizon, horizon).cpu().numpy()

    def _decide(self, reflect: list[Context], advantages: np.ndarray) -> str:
        if self.config.aggregation == "decode":
            return self._decode(reflect, advantages)
        if self.config.batched:
            proposals = self.policy.propose(reflect, width=1)
        else:
            proposals = [self.policy.propose([c], width=1)[0] for c in reflect]
        answers = [(p.actions[0], p.log_probs[0]) for p in proposals]
        if self.config.aggregation == "best_of_n":
            return max(answers, key=lambda a: a[1])[0]
        votes = Counter(action for action, _ in answers)
        best_score = {a: max(lp for b, lp in answers if b == a) for a in votes}
        return max(votes, key=lambda a: (votes[a], best_score[a]))  # majority, ties by probability

    def _decode(self, reflect: list[Context], advantages: np.ndarray) -> str:
        """All K reflect contexts advance with the same token from the aggregated distribution."""
        cfg, policy = self.config, self.policy
        colors = reflect[0].colors
        settings = dict(
            advantages=torch.as_tensor(advantages), n_base=min(cfg.n_base, len(reflect)), sigma=cfg.sigma,
            alpha1=cfg.alpha1, alpha2=cfg.alpha2, gamma=cfg.gamma, tie_margin=cfg.tie_margin,
            plausibility=cfg.plausibility,
            max_new_tokens=max(len(policy.answer_ids(a)) for a in all_actions(colors)),
            allowed_tokens_fn=lambda ids: policy.allowed_next_tokens(colors, ids.tolist()),
        )
        if not cfg.batched:
            inputs = [policy.build_inputs([c]) for c in reflect]  # one unpadded row each
            tokens = decode_aggregated_unbatched(
                policy.model, [b["input_ids"][0] for b in inputs], eos_token_id=policy.tokenizer.eos_token_id,
                context_kwargs=[{"pixel_values": b["pixel_values"]} for b in inputs], **settings)
            return policy.decode_action(tokens)
        batch = policy.build_inputs(reflect)
        tokens, _ = decode_aggregated(policy.model, batch["input_ids"], batch["attention_mask"],
                                      pixel_values=batch["pixel_values"], **settings)
        return policy.decode_action(tokens)

    def _finish(self, action: str, info: dict[str, Any], obs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
        """Fall back to the proposal when the decoded text is not a well-formed action."""
        final, fallback = executable(action, info["proposed"], obs["colors"])
        if fallback:
            info["fallback"] = fallback
        info["final"] = final
        return final, info


def executable(action: str, proposed: str, colors: list[str]) -> tuple[str, str | None]:
    """The action a step executes: `action` when it is well formed, else the proposal, with why."""
    try:
        parse_action(action, list(colors))
    except ActionParseError as error:
        return proposed, f"{error}; executing the proposal instead"
    return action, None

