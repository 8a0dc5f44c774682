import json

import pytest

from vgmr.env import COLORS, LEVEL_SIZES, Task, generate_task
from vgmr.env.layout import BEAM_THICKNESS


def test_generate_task_is_deterministic_and_round_trips_through_json():
    for seed in range(50):
        task = generate_task(seed, level="hard", config=seed % 5)
        assert generate_task(seed, level="hard", config=seed % 5) == task
        assert Task.from_dict(json.loads(json.dumps(task.to_dict()))) == task


def test_dict_has_the_documented_fields():
    data = generate_task(7).to_dict()
    assert {"seed", "level", "pieces", "dependencies", "initial"} <= data.keys()
    assert all({"color", "kind"} <= piece.keys() for piece in data["pieces"])
    assert set(data["initial"].values()) <= {"inserted", "upright", "lying"}


@pytest.mark.parametrize("level", ["medium", "hard"])
def test_piece_counts_follow_the_level(level):
    low, high = LEVEL_SIZES[level]
    sizes = {len(generate_task(seed, level=level).pieces) for seed in range(200)}
    assert sizes == set(range(low, high + 1))


def test_configurations_share_the_board_and_differ_in_the_start():
    tasks = [generate_task(3, config=c) for c in range(5)]
    assert len({(t.pieces, t.dependencies) for t in tasks}) == 1
    assert len({t.initial for t in tasks}) > 1
    assert all(any(p != "inserted" for _, p in t.initial) for t in tasks)


def test_dependencies_come_from_geometry():
    for seed in range(100):
        task = generate_task(seed)
        for before, after in task.dependencies:
            low, high = task.piece(before), task.piece(after)
            assert low.kind == "beam"
            if high.kind == "beam":  # a crossing beam rests at least one thickness higher
                assert high.pose.z >= low.pose.z + BEAM_THICKNESS - 1e-9
        for piece in task.pieces:
            if piece.kind == "peg":
                assert not task.ancestors[piece.color] and not task.descendants[piece.color]


def test_some_tasks_start_with_a_piece_blocking_a_predecessor():
    def blocked(task):
        inserted = {c for c, p in task.initial if p == "inserted"}
        return any(task.ancestors[c] - inserted for c in inserted)

    share = sum(blocked(generate_task(seed)) for seed in range(200)) / 200
    assert 0.3 < share < 0.9


HAND_WRITTEN = {
    "pieces": [{"color": "red", "kind": "beam"}, {"color": "blue", "kind": "beam"}, {"color": "green", "kind": "nail"}],
    "dependencies": [["red", "blue"], ["blue", "green"]],
    "initial": {"red": "upright", "blue": "inserted", "green": "lying"},
}


def test_a_hand_written_task_without_poses_works():
    task = Task.from_dict(HAND_WRITTEN)
    assert task.colors == ("red", "blue", "green")
    assert task.ancestors["green"] == {"red", "blue"}  # transitive
    assert Task.from_dict(task.to_dict()) == task


@pytest.mark.parametrize(
    "change, field",
    [
        ({"pieces": []}, "pieces"),
        ({"pieces": [{"color": "magenta", "kind": "beam"}]}, "pieces[0].color"),
        ({"pieces": [{"color": "red", "kind": "screw"}]}, "pieces[0].kind"),
        ({"dependencies": [["red", "black"]]}, "dependencies[0]"),
        ({"dependencies": [["red", "blue"], ["blue", "red"]]}, "dependencies"),
        ({"initial": {"red": "floating", "blue": "inserted", "green": "lying"}}, "initial.red"),
        ({"initial": {"red": "upright"}}, "initial"),
    ],
)
def test_a_malformed_task_dict_names_the_bad_field(change, field):
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
        Task.from_dict({**HAND_WRITTEN, **change})


def test_missing_field_is_named():
    data = dict(HAND_WRITTEN)
    del data["initial"]
    with pytest.raises(ValueError, match="'initial' is missing"):
        Task.from_dict(data)


def test_unknown_level_lists_the_allowed_ones():
    with pytest.raises(ValueError, match="medium, hard"):
        generate_task(0, level="easy")


def test_colours_are_from_the_palette():
    assert all(set(generate_task(s).colors) <= set(COLORS) for s in range(50))


@pytest.mark.parametrize("seed, config", [(-1, 0), (0, -2), ("3", 0)])
def test_bad_seed_or_config_is_a_clear_error(seed, config):
    with pytest.raises(ValueError, match="non-negative integer"):
        generate_task(seed, config=config)


def posed(**change):
    data = generate_task(5).to_dict()
    data["pieces"][1]["pose"] = {**data["pieces"][1]["pose"], **change}
    return data


@pytest.mark.parametrize("change", [{"x": float("nan")}, {"z": float("inf")}, {"length": "-inf"}])
def test_a_pose_that_is_not_finite_is_an_error_naming_the_piece_and_the_value(change):
    name, value = next(iter(change.items()))
    with pytest.raises(ValueError, match=rf"'pieces\[1\].pose' has \{{'{name}': {float(value)}\}}; allowed: finite"):
        Task.from_dict(posed(**change))


@pytest.mark.parametrize("change, message", [
    ({"level": "easy"}, "task field 'level'='easy'; allowed: medium, hard"),
    ({"seed": -4}, "task field 'seed'=-4; allowed: a non-negative integer, or null"),
    ({"config": "2"}, "task field 'config'='2'; allowed: a non-negative integer, or null"),
])
def test_an_unknown_level_or_a_bad_seed_in_a_task_dict_is_named(change, message):
    with pytest.raises(ValueError, match=message):
        Task.from_dict({**HAND_WRITTEN, **change})
