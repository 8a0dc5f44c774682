"""The value-guided agent end to end on a tiny real VLM, with the simulator as dynamics."""

import numpy as np
import pytest
import torch

from vgmr.agents.value_guided import ValueGuidedAgent
from vgmr.config import PlannerConfig, load_config
from vgmr.env import AssemblyEnv, Task, parse_action
from vgmr.models import Context, Proposal, Trigger, VLMPolicy
from vgmr.models.dynamics import SimDynamics

# Blue rests on red and was left inserted, so it blocks red: the right first move takes
# blue out; picking red up first gets nowhere (red cannot go in while blue is in).
TASK = Task.from_dict({
    "pieces": [{"color": "red", "kind": "beam"}, {"color": "blue", "kind": "beam"}],
    "dependencies": [["red", "blue"]],
    "initial": {"red": "upright", "blue": "inserted"},
})
WRONG, RIGHT = "pick up red", "pick up blue"


class PlantedPolicy(VLMPolicy):
    """The real tiny VLM, except that the first proposal of an episode ranks the wrong move first."""

    def propose(self, contexts, width=None):
        if contexts[0].kind == "propose" and not contexts[0].history:
            return [Proposal([WRONG, RIGHT][: width or 2], [-0.1, -2.0][: width or 2])]
        return super().propose(contexts, width)


@pytest.fixture(scope="module")
def setting():
    cfg = load_config("smoke")
    env = AssemblyEnv(TASK, config=cfg.env)
    obs, _ = env.reset(seed=0)
    policy = PlantedPolicy(cfg.vlm, seed=0)
    # Teach it to answer with the first action of the plan it reflects on, whatever the
    # feedback: then only the aggregation, ranking paths by Δd, can pick the right one.
    contexts = [
        Context(obs["goal_image"], obs["image"], [], list(TASK.colors), plan=[plan], delta_d=delta)
        for plan in (WRONG, RIGHT) for delta in (-1.0, 1.0)
    ]
    batch = policy.build_inputs(contexts, [c.plan[0] for c in contexts])
    optimizer = torch.optim.AdamW(policy.model.parameters(), lr=3e-3)
    policy.model.train()
    torch.manual_seed(0)
    for _ in range(150):
        loss = policy.loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.05, f"the tiny VLM did not learn to copy the plan (loss {loss.item():.3f})"
    policy.model.eval()
    obs = {**obs, "colors": list(TASK.colors), "task": TASK, "state": env.get_state()}
    return policy, env, obs


ORACLE = PlannerConfig(num_paths=2, beam_width=1, horizon=1, n_base=1, value="oracle", use_trigger=False)


def test_reflection_with_oracle_value_corrects_the_planted_proposal(setting):
    policy, env, obs = setting
    action, info = ValueGuidedAgent(policy, SimDynamics(env), ORACLE).act(obs, [])
    assert info["proposed"] == WRONG and info["reflected"]
    assert info["plans"] == [[WRONG], [RIGHT]] and info["advantages"] == [-1.0, 1.0]
    assert action == RIGHT == info["final"]
    assert set(info["seconds"]) == {"propose", "imagine", "critic", "decode"}


def test_explain_shows_the_step_that_act_takes(setting):
    policy, env, obs = setting
    agent = ValueGuidedAgent(policy, SimDynamics(env), ORACLE)
    step = agent.explain(obs, [])
    assert step.action == agent.act(obs, [])[0] == RIGHT and step.proposed == WRONG
    assert [p.actions for p in step.paths] == [[WRONG], [RIGHT]] and list(step.advantages) == [-1.0, 1.0]
    assert step.path_probs.shape == (2, len(step.tokens)) and step.aggregated.shape == (len(step.tokens),)
    np.testing.assert_allclose(step.aggregated.sum(), 1.0, atol=1e-5)  # the allowed tokens hold all the mass
    assert step.tokens[int(step.aggregated.argmax())] == policy.tokenizer.convert_ids_to_tokens(
        policy.answer_ids(RIGHT))[0]


def test_critic_estimates_are_clipped_to_the_horizon(setting):
    policy, env, obs = setting

    class Overconfident(torch.nn.Module):
        def forward(self, images, futures, goals, plans):
            return torch.tensor([9.0, -7.5])

    config = PlannerConfig(**{**ORACLE.__dict__, "value": "critic"})
    _, info = ValueGuidedAgent(policy, SimDynamics(env), config, critic=Overconfident()).act(obs, [])
    assert info["advantages"] == [1.0, -1.0]  # H = 1


@pytest.mark.parametrize("aggregation", ["best_of_n", "majority"])
def test_post_hoc_aggregations_give_well_formed_actions(setting, aggregation):
    policy, env, obs = setting
    config = PlannerConfig(**{**ORACLE.__dict__, "aggregation": aggregation, "horizon": 2, "beam_width": 2})
    action, info = ValueGuidedAgent(policy, SimDynamics(env), config).act(obs, [])
    parse_action(action, TASK.colors)
    assert all(len(plan) == 2 for plan in info["plans"])


def test_a_confident_trigger_exits_early_with_the_proposal(setting):
    policy, env, obs = setting
    trigger = Trigger(load_config("smoke").trigger)
    with torch.no_grad():
        trigger.net[-1].bias.fill_(20.0)  # confidence ~1 whatever the hidden state
    config = PlannerConfig(**{**ORACLE.__dict__, "use_trigger": True})
    action, info = ValueGuidedAgent(policy, SimDynamics(env), config, trigger=trigger).act(obs, [])
    assert action == WRONG and not info["reflected"] and info["confidence"] > 0.99


@pytest.mark.parametrize("malformed", ["pick up", "pick up magenta", "pick up blue now", ""])
def test_a_malformed_decoded_action_falls_back_to_the_proposal(setting, monkeypatch, malformed):
    policy, env, obs = setting
    monkeypatch.setattr(policy, "decode_action", lambda ids: malformed)
    action, info = ValueGuidedAgent(policy, SimDynamics(env), ORACLE).act(obs, [])
    assert action == WRONG == info["final"] and "executing the proposal instead" in info["fallback"]


def test_an_episode_with_malformed_outputs_runs_to_the_end(setting, monkeypatch):
    from vgmr.config import EnvConfig
    from vgmr.evaluation.harness import run_episode

    policy, env, _ = setting
    monkeypatch.setattr(policy, "decode_action", lambda ids: "insert the red one please")
    agent = ValueGuidedAgent(policy, SimDynamics(env), ORACLE)
    row = run_episode(agent, TASK, EnvConfig(image_size=64, max_steps=4))
    assert row["steps"] == 4 and row["fallbacks"] == 4


def test_imagined_paths_follow_the_true_states(setting):
    policy, env, obs = setting
    config = PlannerConfig(**{**ORACLE.__dict__, "horizon": 3})
    _, info = ValueGuidedAgent(policy, SimDynamics(env), config).act(obs, [])
    assert all(len(plan) == 3 for plan in info["plans"])


class ContinuesWith:
    """A continuation policy that proposes one action at every imagined image."""

    def __init__(self, action: str):
        self.action = action

    def propose(self, contexts, width=None):
        return [Proposal([self.action], [-0.5]) for _ in contexts]


def test_the_proposing_policy_starts_the_paths_and_the_continuation_policy_continues_them(setting):
    policy, env, obs = setting
    agent = ValueGuidedAgent(policy, SimDynamics(env), PlannerConfig(**{**ORACLE.__dict__, "horizon": 3}))
    agent.continuation_policy = ContinuesWith("insert red")
    _, info = agent.act(obs, [])
    assert info["plans"] == [[WRONG, "insert red", "insert red"], [RIGHT, "insert red", "insert red"]]
    assert info["proposed"] == WRONG  # the proposing policy's


@pytest.mark.parametrize("aggregation", ["decode", "best_of_n"])
def test_one_by_one_gives_the_same_step_as_batched(setting, aggregation):
    policy, env, obs = setting
    config = PlannerConfig(**{**ORACLE.__dict__, "horizon": 2, "beam_width": 2, "aggregation": aggregation})
    batched = ValueGuidedAgent(policy, SimDynamics(env), config).act(obs, [])
    one_by_one = PlannerConfig(**{**config.__dict__, "batched": False})
    single = ValueGuidedAgent(policy, SimDynamics(env), one_by_one).act(obs, [])
    assert single[0] == batched[0]
    assert single[1]["plans"] == batched[1]["plans"] and single[1]["advantages"] == batched[1]["advantages"]


@pytest.mark.parametrize("avoid", [True, False])
def test_a_refused_action_is_not_chosen_again_at_the_same_image(setting, monkeypatch, avoid):
    policy, env, obs = setting
    refused = "insert red"  # nothing is held: the env refuses it and the image stays
    agent = ValueGuidedAgent(policy, SimDynamics(env), PlannerConfig(**{**ORACLE.__dict__, "avoid_refused": avoid}))
    monkeypatch.setattr(agent, "_decide", lambda reflect, advantages: refused)  # reflection answers it
    env.reset(seed=0)
    first, _ = agent.act(obs, [])
    after, *_ = env.step(first)
    assert first == refused and np.array_equal(after["image"], obs["image"])
    action, info = agent.act({**obs, "image": after["image"]}, [first])
    if avoid:
        assert action != refused and info["avoided"] == refused
        assert all(plan[0] != refused for plan in info["plans"])
    else:
        assert action == refused and "avoided" not in info


def test_explain_avoids_what_act_avoids_and_act_may_follow(setting, monkeypatch):
    policy, env, obs = setting
    refused = "insert red"  # nothing is held: the env refuses it and the image stays
    agent = ValueGuidedAgent(policy, SimDynamics(env), ORACLE)
    monkeypatch.setattr(agent, "_decide", lambda reflect, advantages: refused)
    env.reset(seed=0)
    first, _ = agent.act(obs, [])
    after, *_ = env.step(first)
    later = {**obs, "image": after["image"]}
    explanation = agent.explain(later, [first])
    action, info = agent.act(later, [first])
    assert explanation.action == action != refused and info["avoided"] == refused
    assert all(path.actions[0] != refused for path in explanation.paths)


@pytest.mark.parametrize("replay", [True, False])
def test_with_the_hand_rule_a_proposal_already_tried_at_this_image_never_exits_early_when_replaying(setting, replay):
    policy, env, obs = setting
    trigger = Trigger(load_config("smoke").trigger)
    with torch.no_grad():
        trigger.net[-1].bias.fill_(20.0)  # confident whatever the hidden state
    config = PlannerConfig(**{**ORACLE.__dict__, "use_trigger": True, "replay_observed": replay,
                              "never_confident_when_refused_or_tried": True})
    agent = ValueGuidedAgent(policy, SimDynamics(env), config, trigger=trigger)
    history = ["pick up blue"]
    proposed = policy.propose([Context(obs["goal_image"], obs["image"], history, list(TASK.colors))])[0].actions[0]
    agent.observed.chose(obs["image"], proposed)  # the episode tried it here before and moved on
    agent.observed.observe(np.zeros_like(obs["image"]), [*history, proposed])
    action, info = agent.act(obs, history)
    assert info["proposed"] == proposed and info["reflected"] == replay
    assert info.get("never_confident") == ("tried" if replay else None) and ("confidence" in info) != replay


def test_without_the_hand_rule_the_trigger_decides_at_a_proposal_already_tried(setting):
    policy, env, obs = setting
    trigger = Trigger(load_config("smoke").trigger)
    with torch.no_grad():
        trigger.net[-1].bias.fill_(20.0)  # confident whatever the hidden state
    config = PlannerConfig(**{**ORACLE.__dict__, "use_trigger": True, "replay_observed": True,
                              "never_confident_when_refused_or_tried": False})
    agent = ValueGuidedAgent(policy, SimDynamics(env), config, trigger=trigger)
    history = ["pick up blue"]
    proposed = policy.propose([Context(obs["goal_image"], obs["image"], history, list(TASK.colors))])[0].actions[0]
    agent.observed.chose(obs["image"], proposed)
    agent.observed.observe(np.zeros_like(obs["image"]), [*history, proposed])
    action, info = agent.act(obs, history)
    assert action == proposed and not info["reflected"] and "never_confident" not in info
    assert info["confidence"] > 0.99


def test_a_trigger_on_the_proposal_s_confidence_reads_no_hidden_state(setting, monkeypatch):
    import dataclasses

    policy, env, obs = setting
    trigger = Trigger(dataclasses.replace(load_config("smoke").trigger, inputs="confidence"))
    read = []
    monkeypatch.setattr(policy, "hidden_state", lambda *args: read.append(args))
    config = PlannerConfig(**{**ORACLE.__dict__, "use_trigger": True})
    _, info = ValueGuidedAgent(policy, SimDynamics(env), config, trigger=trigger).act(obs, [])
    # the planted proposal's candidates (-0.1, -2.0): the trigger read their confidence, not the VLM's state
    expected = trigger.predict(trigger.features(None, [[-0.1, -2.0]]))[0].item()
    assert not read and info["confidence"] == pytest.approx(expected)
