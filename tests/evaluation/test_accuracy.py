from vgmr.config import load_config
from vgmr.env import Expert, State, Task, generate_task
from vgmr.evaluation.accuracy import decision_kind, proposal_accuracy
from vgmr.models import VLMPolicy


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
    assert 0 <= result["all"] <= 1
    task = generate_task(0, level="medium")
    assert sum(result[f"n_{k}"] for k in ("held", "pick", "unblock")) == len(Expert(task).plan(State.initial(task)))
