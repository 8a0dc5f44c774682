"""Method names of the paper's figures -> agents built from a pipeline's checkpoints.

| method                | policy     | what it does                                               |
|-----------------------|------------|------------------------------------------------------------|
| random                | -          | uniformly random well-formed actions (the floor)           |
| zero_shot             | -          | a chat model over an OpenAI-compatible endpoint            |
| mcts                  | pretrain   | VLM-prior MCTS, value from the simulator's expert distance |
| bc                    | pretrain   | the top proposal, no reflection                            |
| reflectvlm            | reflectvlm | one greedy imagined future image in the reflect prompt     |
| ours                  | posttrain  | trigger, K imagined paths, critic Δd, aggregated decoding  |
| ours_oracle           | posttrain  | ours with the simulator's true Δd                          |
| ours_single_path      | posttrain  | ours with K = 1                                            |
| ours_best_of_n        | posttrain  | ours, the K answers merged by probability score            |
| ours_majority         | posttrain  | ours, the K answers merged by majority vote                |
| ours_w1               | posttrain  | ours with beam width W = 1                                 |
| ours_always_reflect   | posttrain  | ours with the trigger off                                  |
| ours_oracle_always_reflect | posttrain | true Δd, trigger off: the framework's ceiling         |
| ours_proposal_only    | posttrain  | the post-trained proposal alone (Fig. 2b's comparison)     |
"""

from __future__ import annotations

import dataclasses

from vgmr.agents.base import Agent, RandomAgent
from vgmr.agents.bc import BCAgent
from vgmr.agents.mcts import MCTSAgent
from vgmr.agents.reflectvlm import ReflectVLMAgent
from vgmr.agents.zero_shot import ZeroShotAgent
from vgmr.models.dynamics import SimDynamics
from vgmr.planner.agent import ValueGuidedAgent
from vgmr.training.pipeline import Pipeline

# Each ablation of ours as its change to the planner configuration.
OURS = {
    "ours": {},
    "ours_oracle": {"value": "oracle"},
    "ours_single_path": {"num_paths": 1},
    "ours_best_of_n": {"aggregation": "best_of_n"},
    "ours_majority": {"aggregation": "majority"},
    "ours_w1": {"beam_width": 1},
    "ours_always_reflect": {"use_trigger": False},
    "ours_oracle_always_reflect": {"value": "oracle", "use_trigger": False},
}
METHODS = ("random", "zero_shot", "mcts", "bc", "reflectvlm", *OURS, "ours_proposal_only")
DYNAMICS = ("sim", "diffusion")
USES_DYNAMICS = ("reflectvlm", *OURS)


def _check(method: str, dynamics: str) -> None:
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: {', '.join(METHODS)}")
    if method in USES_DYNAMICS and dynamics not in DYNAMICS:
        raise ValueError(f"method {method!r} needs --dynamics; allowed: {', '.join(DYNAMICS)}")


def build_agent(method: str, dynamics: str, pipeline: Pipeline, seed: int = 0) -> Agent:
    """The agent of `method` (with `dynamics` where it imagines) from `pipeline`'s checkpoints."""
    _check(method, dynamics)
    config = pipeline.config
    if method == "random":
        return RandomAgent(seed)
    if method == "zero_shot":
        return ZeroShotAgent(config.zero_shot)
    if method in ("mcts", "bc"):
        policy = pipeline.load_policy("pretrain")
        if method == "bc":
            return BCAgent(policy)
        return MCTSAgent(policy, config.planner.mcts_simulations, config.planner.mcts_exploration,
                         top_k=config.vlm.num_candidates)
    if method == "ours_proposal_only":
        return BCAgent(pipeline.load_policy("posttrain"))
    model = _dynamics(dynamics, pipeline)
    if method == "reflectvlm":
        return ReflectVLMAgent(pipeline.load_policy("reflectvlm"), model, config.planner.horizon)
    planner = dataclasses.replace(config.planner, **OURS[method])
    critic = pipeline.load_critic() if planner.value == "critic" else None
    trigger = pipeline.load_trigger() if planner.use_trigger else None
    return ValueGuidedAgent(pipeline.load_policy("posttrain"), model, planner, critic=critic, trigger=trigger,
                            trigger_threshold=config.trigger.threshold)


def models_used(method: str, dynamics: str, pipeline: Pipeline) -> list[str]:
    """The pipeline stages whose checkpoints `build_agent` loads for `method`."""
    _check(method, dynamics)
    if method in ("random", "zero_shot"):
        return []
    if method in ("mcts", "bc"):
        return ["pretrain"]
    if method == "ours_proposal_only":
        return ["posttrain"]
    imagined = ["dynamics"] if dynamics == "diffusion" else []
    if method == "reflectvlm":
        return ["reflectvlm", *imagined]
    planner = dataclasses.replace(pipeline.config.planner, **OURS[method])
    return ["posttrain", *(["critic"] if planner.value == "critic" else []),
            *(["trigger"] if planner.use_trigger else []), *imagined]


# The config section of each stage's model (its inference fields reach the loaded model).
MODEL_SECTIONS = {"pretrain": "vlm", "posttrain": "vlm", "reflectvlm": "vlm", "critic": "critic",
                  "trigger": "trigger", "dynamics": "dynamics"}


def agent_record(method: str, dynamics: str, pipeline: Pipeline, seed: int = 0) -> dict:
    """What the episodes of `build_agent(method, dynamics, pipeline, seed)` depend on: the
    config sections it reads and the fingerprints of the checkpoints it loads (which hash
    their training config and data). Episodes with equal records are comparable."""
    config = pipeline.config.to_dict()
    if method in OURS:  # the planner settings this method runs with, not the base ones
        config["planner"] = dataclasses.asdict(dataclasses.replace(pipeline.config.planner, **OURS[method]))
    models = models_used(method, dynamics, pipeline)
    sections = {"env", *(MODEL_SECTIONS[name] for name in models)}
    if method not in ("random", "zero_shot", "bc", "ours_proposal_only"):
        sections.add("planner")
    if method == "zero_shot":
        sections.add("zero_shot")
    return {"method": method, "dynamics": dynamics, "seed": seed,
            "config": {name: config[name] for name in sorted(sections)},
            "models": {name: pipeline.model_fingerprint(name) for name in models}}


def _dynamics(kind: str, pipeline: Pipeline):
    if kind == "sim":
        return SimDynamics(image_size=pipeline.config.env.image_size)
    return pipeline.load_dynamics()
