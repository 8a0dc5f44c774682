from collections import deque
from itertools import product

from vgmr.env import Expert, Task, all_actions, generate_task, parse_action
from vgmr.env.rules import State, is_success, transition


def true_distances(task):
    """Breadth-first search backwards from the goal over every symbolic state."""
    states = []
    for placements in product(("inserted", "upright", "lying"), repeat=len(task.colors)):
        base = tuple(zip(task.colors, placements))
        states.append(State(base))
        states += [State(base, c) for c, p in base if p != "inserted"]
    actions = [parse_action(a, task.colors) for a in all_actions(task.colors)]
    predecessors = {s: [] for s in states}
    for state in states:
        for action in actions:
            nxt, error = transition(task, state, action)
            if error is None and nxt != state:
                predecessors[nxt].append(state)
    goal = State(tuple((c, "inserted") for c in task.colors))
    distance, queue = {goal: 0}, deque([goal])
    while queue:
        state = queue.popleft()
        for prev in predecessors[state]:
            if prev not in distance:
                distance[prev] = distance[state] + 1
                queue.append(prev)
    return distance


def test_expert_distance_is_optimal_against_breadth_first_search():
    tasks = [generate_task(seed, level="medium") for seed in range(12)]
    tasks += [t for t in (generate_task(seed) for seed in range(40)) if len(t.colors) == 5][:4]
    for task in tasks:
        expert, distances = Expert(task), true_distances(task)
        for state, distance in distances.items():
            assert expert.distance(state) == distance, (task.to_dict(), state)
            if distance:  # and the expert's action is on a shortest path
                nxt, error = transition(task, state, parse_action(expert.act(state), task.colors))
                assert error is None and distances[nxt] == distance - 1


def test_expert_solves_200_hard_tasks_with_distance_falling_by_one():
    for seed in range(200):
        task = generate_task(seed, level="hard", config=seed % 5)
        expert, state = Expert(task), State.initial(task)
        distance = expert.distance(state)
        for _ in range(50):
            if is_success(state):
                break
            state, error = transition(task, state, parse_action(expert.act(state), task.colors))
            assert error is None
            assert expert.distance(state) == distance - 1
            distance -= 1
        assert is_success(state) and distance == 0


def test_expert_takes_blockers_out_first():
    for seed in range(200):
        task = generate_task(seed)
        expert, state = Expert(task), State.initial(task)
        blockers = set(expert.blockers(state))
        if not blockers:
            continue
        plan = expert.plan(state)
        first = plan[: 2 * len(blockers)]
        assert {a.split()[-1] for a in first[::2]} == blockers
        assert all(a.startswith("pick up") for a in first[::2])
        assert all(a.startswith("put down") for a in first[1::2])


def test_ties_go_bottom_up():
    task = Task.from_dict({
        "pieces": [
            {"color": "red", "kind": "beam", "pose": {"x": 0, "y": 0, "z": 0.015, "axis": "x", "length": 0.2}},
            {"color": "blue", "kind": "beam", "pose": {"x": 0, "y": 0.05, "z": 0.0, "axis": "x", "length": 0.2}},
        ],
        "dependencies": [],
        "initial": {"red": "upright", "blue": "upright"},
    })
    assert Expert(task).act(State.initial(task)) == "pick up blue"
    assert Expert(task).goal_order() == ["blue", "red"]
