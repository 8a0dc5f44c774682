from vgmr.config import load_config
from vgmr.env import Expert, State, Task, generate_task
from vgmr.evaluation.accuracy import decision_kind, describe_accuracy, expert_steps, proposal_accuracy
from vgmr.models import VLMPolicy, describe_scene
from vgmr.models.prompts import SCENE_FIELDS, scene_fields


def test_decision_kinds():
    task = Task.from_dict({
        "pieces": [{"color": "red", "kind": "beam"}, {"color": "blue", "kind": "beam"}],
        "dependencies": [["red", "blue"]],
        "initial": {"red": "upright", "blue": "inserted"},
    })
    expert, state = Expert(task), State.initial(task)
    assert decision_kind(expert, state) == "unblock"
    assert decision_kind(expert, State(state.placements, "red")) == "held"
    assert decision_kind(expert, State((("red", "upright"), ("blue", "upright")))) == "pick"


def test_accuracy_counts_every_expert_state():
    cfg = load_config("smoke")
    result = proposal_accuracy(VLMPolicy(cfg.vlm), [0], 1, level="medium", image_size=cfg.env.image_size)
    assert 0 <= result["all"] <= result["optimal_all"] <= 1  # the expert's action is optimal
    task = generate_task(0, level="medium")
    assert sum(result[f"n_{k}"] for k in ("held", "pick", "unblock")) == len(Expert(task).plan(State.initial(task)))


def test_reflection_accuracy_separates_search_from_decoding():
    import dataclasses

    import pytest

    from vgmr.agents.value_guided import ValueGuidedAgent
    from vgmr.evaluation.accuracy import reflection_accuracy
    from vgmr.models.dynamics import SimDynamics

    cfg = load_config("smoke")
    planner = dataclasses.replace(cfg.planner, value="oracle", use_trigger=False)
    agent = ValueGuidedAgent(VLMPolicy(cfg.vlm), SimDynamics(image_size=cfg.env.image_size), planner)
    steps = list(expert_steps([0], 1, level="medium", image_size=cfg.env.image_size))
    result = reflection_accuracy(agent, steps)
    task = generate_task(0, level="medium")
    assert sum(result[f"n_{k}"] for k in ("held", "pick", "unblock")) == len(Expert(task).plan(State.initial(task)))
    assert all(0 <= result[f"{name}_all"] <= 1 for name in ("proposal", "reflected", "best_path", "in_paths"))
    assert result["best_path_all"] <= result["in_paths_all"]
    # the oracle's value is the truth: it orders every pair of paths right
    assert result["n_pairs"] == 0 or result["ranking_accuracy"] == 1
    assert result["reflected_optimal"] - result["proposal_optimal"] == pytest.approx(result["fixed"] - result["broke"])
    assert reflection_accuracy(agent, steps[:3])["n"] == 3
    triggered = dataclasses.replace(planner, use_trigger=True)
    with pytest.raises(ValueError, match="use_trigger=False"):
        reflection_accuracy(ValueGuidedAgent(agent.policy, agent.dynamics, triggered, trigger=object()), steps)


class _Describer:
    """Answers describe contexts from a list of prepared answers, in order."""

    def __init__(self, answers):
        self.answers = iter(answers)

    def describe(self, contexts):
        return [next(self.answers) for _ in contexts]


def test_describe_accuracy_scores_each_field_of_the_description():
    steps = list(expert_steps([0], 1, level="medium", image_size=32))
    truths = [describe_scene(Expert(s.obs["task"]), s.obs["state"]) for s in steps]
    assert list(scene_fields(truths[0])) == list(SCENE_FIELDS)
    # right everywhere but the order on the first state; nothing parseable on the second
    answers = [truths[0].rsplit(" : ", 1)[0] + " : wrong", "noise", *truths[2:]]
    result = describe_accuracy(_Describer(answers), [0], 1, level="medium", image_size=32, batch_size=3)
    n = len(steps)
    assert result["n"] == n and result["bottom to top"] == (n - 2) / n and result["in hand"] == (n - 1) / n
    cfg = load_config("smoke")
    untrained = describe_accuracy(VLMPolicy(cfg.vlm), [0], 1, level="medium", image_size=cfg.env.image_size)
    assert untrained["n"] == n and all(0 <= untrained[name] <= 1 for name in SCENE_FIELDS)


def test_ranked_pairs_count_only_pairs_whose_truth_differs():
    from vgmr.evaluation.accuracy import ranked_pairs

    # truth 3, 1, 1: pairs (0, 1) and (0, 2); the estimates order (0, 1) right, tie (0, 2) wrong
    assert ranked_pairs([2.5, 0.3, 2.5], [3, 1, 1]) == {"pairs": 2, "right": 1}
    assert ranked_pairs([0.0, 0.0], [2, 2]) == {}


def test_feedback_sensitivity_reports_each_feedback_value():
    import dataclasses

    from vgmr.agents.value_guided import ValueGuidedAgent
    from vgmr.evaluation.accuracy import feedback_sensitivity
    from vgmr.models.dynamics import SimDynamics

    cfg = load_config("smoke")
    planner = dataclasses.replace(cfg.planner, value="oracle", use_trigger=False)
    agent = ValueGuidedAgent(VLMPolicy(cfg.vlm), SimDynamics(image_size=cfg.env.image_size), planner)
    result = feedback_sensitivity(agent, [0], 1, level="medium", image_size=cfg.env.image_size, max_states=2)
    h = cfg.planner.horizon
    assert set(result) == {f"repeat_at_{v:+d}" for v in (h, 0, -h)} | {"n_plans"}
    assert result["n_plans"] == 2 * cfg.planner.num_paths
    assert all(0 <= result[f"repeat_at_{v:+d}"] <= 1 for v in (h, 0, -h))
