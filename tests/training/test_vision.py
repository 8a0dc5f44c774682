"""Vision-tower pre-training: the labels follow the rules, the head learns them, the tower travels."""

import pytest
import torch

from vgmr.config import load_config
from vgmr.env import COLORS, AssemblyEnv, Expert, State, Task
from vgmr.models import VLMPolicy
from vgmr.training.vision import MASKED, PLACEMENT_CLASSES, PerceptionObjective, collate, perception_labels

# red under blue (a crossing), green nailed through blue; red off the board, blue in: blue blocks red.
TASK = Task.from_dict({
    "seed": None, "level": "hard", "config": None,
    "pieces": [{"color": "red", "kind": "beam"}, {"color": "blue", "kind": "beam"}, {"color": "green", "kind": "nail"}],
    "dependencies": [["red", "blue"], ["blue", "green"]],
    "initial": {"red": "lying", "blue": "inserted", "green": "upright"},
})
I = {color: i for i, color in enumerate(COLORS)}


@pytest.fixture(scope="module")
def policy():
    return VLMPolicy(load_config("smoke").vlm, seed=0)


def batch_of(states: list[State]) -> dict:
    env = AssemblyEnv(TASK, image_size=64)
    obs = env.reset()[0]
    rows = []
    for state in states:
        rows.append({"goal_image": obs["goal_image"], "image": env.render_state(state),
                     **perception_labels(Expert(TASK), state)})
    env.close()
    return collate(rows)


def test_labels_give_the_ancestor_relation_placements_and_blockers():
    state = State.initial(TASK).replace("green", "upright", "green")  # green in hand
    labels = perception_labels(Expert(TASK), state)
    before, placement, blocking = labels["before"], labels["placement"], labels["blocking"]
    assert before[I["red"], I["blue"]] == 1 and before[I["blue"], I["red"]] == 0
    assert before[I["red"], I["green"]] == 1  # an ancestor through blue, not only a direct one
    assert before[I["red"], I["red"]] == MASKED and before[I["red"], I["white"]] == MASKED
    assert (before != MASKED).sum() == 3 * 2
    assert [PLACEMENT_CLASSES[placement[I[c]]] for c in ("red", "blue", "green", "white")] == [
        "lying", "inserted", "held upright", "absent"]
    assert blocking[I["blue"]] == 1 and blocking[I["red"]] == 0 and blocking[I["white"]] == MASKED


def test_the_objective_shapes_and_its_loss_reaches_the_tower(policy):
    objective = PerceptionObjective(policy)
    batch = batch_of([State.initial(TASK), State.initial(TASK).replace("blue", "upright", None)])
    before, placement, blocking = objective.predict(batch)
    n = len(COLORS)
    assert before.shape == (2, n, n) and placement.shape == (2, n, len(PLACEMENT_CLASSES)) and blocking.shape == (2, n)
    loss = objective(batch)
    loss.backward()
    assert torch.isfinite(loss) and policy.vision_tower.embeddings.patch_embedding.weight.grad.abs().sum() > 0


def test_the_head_fits_a_batch_and_the_saved_tower_starts_a_policy(policy, tmp_path):
    torch.manual_seed(0)
    objective = PerceptionObjective(policy)
    batch = batch_of([State.initial(TASK), State.initial(TASK).replace("blue", "upright", None)])
    optimizer = torch.optim.AdamW(objective.parameters(), lr=3e-3)
    first = objective(batch).item()
    for _ in range(60):
        optimizer.zero_grad()
        loss = objective(batch)
        loss.backward()
        optimizer.step()
    assert loss.item() < 0.1 * first
    objective.eval()
    expected = objective.predict(batch)
    objective.save_pretrained(tmp_path / "vision")

    fresh = VLMPolicy(load_config("smoke").vlm, seed=1)
    restored = PerceptionObjective(fresh)
    restored.load_pretrained(tmp_path / "vision")
    restored.eval()
    for got, want in zip(restored.predict(batch), expected):
        torch.testing.assert_close(got, want)

    started = VLMPolicy(load_config("smoke").vlm, seed=2)
    started.load_vision_tower(tmp_path / "vision")
    for name, weight in policy.vision_tower.state_dict().items():
        assert torch.equal(started.vision_tower.state_dict()[name], weight), name


def test_a_missing_tower_directory_is_named(policy, tmp_path):
    with pytest.raises(FileNotFoundError, match="vision"):
        policy.load_vision_tower(tmp_path / "vision")
