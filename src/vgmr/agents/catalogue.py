"""The method catalogue: every method of the paper's figures as one `MethodSpec`.

A spec says which trained policy a method runs, whether it imagines futures (and so takes
`--dynamics sim|diffusion`), how it changes the planner configuration, and how its agent
is built. The command line's choices, `build_agent`, the models a run loads and the run
record all derive from `METHODS`, so adding a method is one entry.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from vgmr.agents.base import Agent, RandomAgent
from vgmr.agents.bc import BCAgent
from vgmr.agents.mcts import MCTSAgent
from vgmr.agents.reflectvlm import ReflectVLMAgent
from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.agents.zero_shot import ZeroShotAgent
from vgmr.config import PlannerConfig
from vgmr.models.dynamics import Dynamics, SimDynamics
from vgmr.models.store import CheckpointStore

DYNAMICS = ("sim", "diffusion")


@dataclass(frozen=True)
class MethodSpec:
    """One method: what it loads and how its agent is built."""

    name: str
    summary: str
    """one line for the command line's help and the docs"""
    build: Callable[[MethodSpec, CheckpointStore, Dynamics | None, int], Agent]
    """(spec, store, dynamics model or None, seed) -> the agent"""
    policy: str | None = None
    """the training stage whose VLM the method runs (None: no VLM)"""
    imagines: bool = False
    """whether it imagines futures with a dynamics model (sim or diffusion)"""
    planner: dict[str, Any] = field(default_factory=dict)
    """overrides of the planner configuration (ours' ablations)"""
    planner_fields: tuple[str, ...] | None = ()
    """the planner fields that shape its episodes, which go into the run record (None: every one)"""

    def planner_config(self, base: PlannerConfig) -> PlannerConfig:
        return dataclasses.replace(base, **self.planner)

    def stages(self, base: PlannerConfig, dynamics: str, gate_refusals: bool, gate_reads_order: bool) -> list[str]:
        """The training stages whose checkpoints the agent loads (the validity model's with the
        diffusion dynamics when `gate_refusals`, and the gate's perception head when the gate asks it
        about the goal's order)."""
        planner = self.planner_config(base)
        value_guided = self.build is _value_guided
        diffusion = self.imagines and dynamics == "diffusion"
        return [
            *([self.policy] if self.policy else []),
            *(["critic"] if value_guided and planner.value == "critic" else []),
            *(["trigger"] if value_guided and planner.use_trigger else []),
            *(["dynamics"] if diffusion else []),
            *(["validity"] if diffusion and gate_refusals else []),
            *(["gate_perception"] if diffusion and gate_refusals and gate_reads_order else []),
        ]


def _random(spec: MethodSpec, store: CheckpointStore, dynamics: Dynamics | None, seed: int) -> Agent:
    return RandomAgent(seed)


def _zero_shot(spec: MethodSpec, store: CheckpointStore, dynamics: Dynamics | None, seed: int) -> Agent:
    return ZeroShotAgent(store.config.zero_shot)


def _proposal(spec: MethodSpec, store: CheckpointStore, dynamics: Dynamics | None, seed: int) -> Agent:
    return BCAgent(store.load_policy(spec.policy), avoid_refused=store.config.planner.avoid_refused,
                   width=store.config.vlm.num_candidates)


def _mcts(spec: MethodSpec, store: CheckpointStore, dynamics: Dynamics | None, seed: int) -> Agent:
    planner = store.config.planner
    return MCTSAgent(store.load_policy(spec.policy), planner.mcts_simulations, planner.mcts_exploration,
                     top_k=store.config.vlm.num_candidates)


def _reflectvlm(spec: MethodSpec, store: CheckpointStore, dynamics: Dynamics | None, seed: int) -> Agent:
    planner = store.config.planner
    return ReflectVLMAgent(store.load_policy(spec.policy), dynamics, planner.horizon, planner.avoid_refused,
                           planner.replay_observed, width=store.config.vlm.num_candidates)


def _value_guided(spec: MethodSpec, store: CheckpointStore, dynamics: Dynamics | None, seed: int) -> Agent:
    planner = spec.planner_config(store.config.planner)
    return ValueGuidedAgent(store.load_policy(spec.policy), dynamics, planner,
                            critic=store.load_critic() if planner.value == "critic" else None,
                            trigger=store.load_trigger() if planner.use_trigger else None)


def _ours(name: str, summary: str, **planner: Any) -> MethodSpec:
    return MethodSpec(name, summary, _value_guided, policy="posttrain", imagines=True, planner=planner,
                      planner_fields=None)


METHODS: dict[str, MethodSpec] = {spec.name: spec for spec in (
    MethodSpec("random", "uniformly random well-formed actions (the floor)", _random),
    MethodSpec("zero_shot", "a chat model over an OpenAI-compatible endpoint", _zero_shot),
    MethodSpec("mcts", "VLM-prior MCTS, value from the simulator's expert distance", _mcts, policy="pretrain",
               planner_fields=("mcts_simulations", "mcts_exploration")),
    MethodSpec("bc", "the pre-trained policy's top proposal, no reflection", _proposal, policy="pretrain",
               planner_fields=("avoid_refused",)),
    MethodSpec("reflectvlm", "one greedy imagined future image in the reflect prompt", _reflectvlm,
               policy="reflectvlm", imagines=True, planner_fields=("horizon", "avoid_refused", "replay_observed")),
    _ours("ours", "trigger, K imagined paths, critic Δd, aggregated decoding"),
    _ours("ours_oracle", "ours with the simulator's true Δd", value="oracle"),
    _ours("ours_single_path", "ours with K = 1", num_paths=1),
    _ours("ours_best_of_n", "ours, the K answers merged by probability score", aggregation="best_of_n"),
    _ours("ours_majority", "ours, the K answers merged by majority vote", aggregation="majority"),
    _ours("ours_w1", "ours with beam width W = 1", beam_width=1),
    _ours("ours_always_reflect", "ours with the trigger off: reflection on every step", use_trigger=False),
    _ours("ours_oracle_always_reflect", "true Δd and the trigger off: the framework's ceiling", value="oracle",
          use_trigger=False),
    MethodSpec("ours_proposal_only", "the post-trained policy's top proposal alone (Fig. 2b)", _proposal,
               policy="posttrain", planner_fields=("avoid_refused",)),
)}


def method_spec(method: str, dynamics: str) -> MethodSpec:
    """The spec of `method`, checking that `dynamics` fits it ("none" for methods that do not imagine)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    spec = METHODS[method]
    if spec.imagines and dynamics not in DYNAMICS:
        raise ValueError(f"method {method!r} imagines futures: --dynamics must be one of {', '.join(DYNAMICS)}, "
                         f"got {dynamics!r}")
    return spec


def dynamics_kinds(method: str) -> tuple[str, ...]:
    """The dynamics a method runs with: sim and diffusion if it imagines, else none."""
    return DYNAMICS if METHODS[method].imagines else ("none",)


def build_agent(method: str, dynamics: str, store: CheckpointStore, seed: int = 0) -> Agent:
    """The agent of `method` (with `dynamics` where it imagines) from `store`'s checkpoints."""
    spec = method_spec(method, dynamics)
    model = None
    if spec.imagines:
        model = SimDynamics(image_size=store.config.env.image_size) if dynamics == "sim" else store.load_dynamics()
    return spec.build(spec, store, model, seed)


# The config section of each stage's model (its inference fields reach the loaded model).
MODEL_SECTIONS = {"pretrain": "vlm", "posttrain": "vlm", "reflectvlm": "vlm", "critic": "critic",
                  "trigger": "trigger", "dynamics": "dynamics", "validity": "validity", "vision": "vlm",
                  "gate_perception": "vlm"}


def agent_record(method: str, dynamics: str, store: CheckpointStore, seed: int = 0) -> dict:
    """What the episodes of `build_agent(method, dynamics, store, seed)` depend on: the config
    sections it reads (the planner as the method runs it), the fingerprints of the checkpoints
    it loads, which hash their training config and data, and the digests of their weights,
    which tell damaged or replaced weights apart. Episodes with equal records are comparable."""
    spec = method_spec(method, dynamics)
    config = store.config.to_dict()
    runs_with = spec.planner_config(store.config.planner)
    planner = {name: value for name, value in dataclasses.asdict(runs_with).items()
               if name not in runs_with.inert_fields()}
    fields = planner if spec.planner_fields is None else spec.planner_fields
    config["planner"] = {name: planner[name] for name in fields}
    stages = spec.stages(store.config.planner, dynamics, store.config.dynamics.gate_refusals,
                         store.config.validity.insert_threshold > 0)
    sections = {"env", *(MODEL_SECTIONS[stage] for stage in stages)}
    if fields:
        sections.add("planner")
    if method == "zero_shot":
        sections.add("zero_shot")
    return {"method": method, "dynamics": dynamics, "seed": seed,
            "config": {name: config[name] for name in sorted(sections)},
            "models": {stage: store.fingerprint(stage) for stage in stages},
            "weights": {stage: store.weights_digest(stage) for stage in stages}}
