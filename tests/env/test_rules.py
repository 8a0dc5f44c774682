from vgmr.env import Task, parse_action
from vgmr.env.rules import State, failed, transition

# red < blue < green (green rests on blue, which rests on red); yellow is free.
TASK = Task.from_dict({
    "pieces": [{"color": c, "kind": "beam"} for c in ("red", "blue", "green", "yellow")],
    "dependencies": [["red", "blue"], ["blue", "green"]],
    "initial": {"red": "upright", "blue": "lying", "green": "inserted", "yellow": "inserted"},
})


def step(state, text):
    return transition(TASK, state, parse_action(text, TASK.colors))


def test_hand_holds_one_piece():
    state, error = step(State.initial(TASK), "pick up red")
    assert error is None and state.held == "red"
    same, error = step(state, "pick up blue")
    assert same == state and "already holds red" in error


def test_put_down_keeps_orientation_and_reorient_needs_the_piece_in_hand():
    start = State.initial(TASK)
    _, error = step(start, "reorient blue")
    assert "not in the hand" in error
    held, _ = step(start, "pick up blue")
    down, _ = step(held, "put down blue")
    assert down.placement("blue") == "lying" and down.held is None
    upright, error = step(held, "reorient blue")
    assert error is None and upright.placement("blue") == "upright"
    _, error = step(upright, "reorient blue")
    assert "already upright" in error


def test_insert_needs_all_ancestors_in_and_no_descendant_in():
    start = State.initial(TASK)
    # green is left inserted, so it blocks red two levels below it.
    held, _ = step(start, "pick up red")
    _, error = step(held, "insert red")
    assert "green blocks red" in error
    lying, _ = step(step(start, "pick up blue")[0], "insert blue")
    assert lying.held == "blue"


def test_an_inserted_piece_is_held_in_place_by_any_inserted_descendant():
    state = State.from_dict(
        {"pieces": {"red": "inserted", "blue": "upright", "green": "inserted", "yellow": "inserted"}, "held": None})
    same, error = step(state, "pick up red")
    assert same == state and "green holds it in place" in error
    out, error = step(state, "pick up green")
    assert error is None and out.held == "green" and out.placement("green") == "upright"


def test_lying_piece_must_be_reoriented_before_insert():
    state = State.from_dict(
        {"pieces": {"red": "inserted", "blue": "lying", "green": "upright", "yellow": "inserted"}, "held": "blue"})
    _, error = step(state, "insert blue")
    assert "reorient it first" in error


def test_done_is_invalid_until_assembled():
    _, error = step(State.initial(TASK), "done")
    assert "not assembled" in error
    full = State(tuple((c, "inserted") for c in TASK.colors))
    assert step(full, "done")[1] is None


def test_failed_insert_drops_the_piece_lying_and_other_failures_change_nothing():
    state = State.from_dict(
        {"pieces": {"red": "upright", "blue": "lying", "green": "upright", "yellow": "inserted"}, "held": "red"})
    dropped = failed(state, parse_action("insert red"))
    assert dropped.placement("red") == "lying" and dropped.held is None
    assert failed(state, parse_action("put down red")) == state


def test_state_round_trips_through_its_dict():
    state = State.from_dict(
        {"pieces": {"red": "upright", "blue": "lying", "green": "upright", "yellow": "inserted"}, "held": "blue"})
    assert State.from_dict(state.to_dict()) == state
