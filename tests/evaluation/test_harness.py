import contextlib
import csv
import json
from functools import partial
from pathlib import Path

import pytest
import torch

from vgmr.agents import RandomAgent
from vgmr.config import EnvConfig
from vgmr.env import Expert, all_actions, generate_task
from vgmr.evaluation.episode_files import merge_parts, part_path
from vgmr.evaluation.harness import evaluate, one_step_advantage, record_path, run_episode

ENV = EnvConfig(image_size=32, max_steps=30)


class RevisingAgent:
    """Proposes an invalid action, then 'reflects' to a different one every step."""

    def act(self, obs, history):
        return "done", {"proposed": f"insert {obs['colors'][0]}", "reflected": True}


def test_random_floor_fails_and_rows_are_complete():
    task = generate_task(0)
    row = run_episode(RandomAgent(seed=0), task, ENV)
    assert row["success"] == 0 and row["steps"] == ENV.max_steps and row["sec_per_step"] >= 0


def test_revisions_record_true_advantages():
    task = generate_task(1)
    row = run_episode(RevisingAgent(), task, ENV)
    revisions = json.loads(row["revisions"])
    assert row["reflections"] == ENV.max_steps == len(revisions)
    assert all(r["advantage_final"] == 0 for r in revisions)  # "done" is invalid: no progress


class TorchRandomAgent:
    """Draws its actions from torch's global generator, as the diffusion dynamics draw their noise."""

    def __init__(self):
        self.actions = []

    def act(self, obs, history):
        actions = all_actions(obs["colors"])
        self.actions.append(actions[int(torch.randint(len(actions), ()))])
        return self.actions[-1], {}


def test_an_episode_draws_the_same_whatever_ran_before_it():
    task = generate_task(2)
    first, again, other = TorchRandomAgent(), TorchRandomAgent(), TorchRandomAgent()
    run_episode(first, task, ENV, reset_seed=7)
    torch.rand(5)  # another episode's draws
    run_episode(again, task, ENV, reset_seed=7)
    run_episode(other, task, ENV, reset_seed=8)
    assert first.actions == again.actions != other.actions


def test_one_step_advantage_of_the_expert_is_one():
    from vgmr.env import State

    task = generate_task(2)
    state, expert = State.initial(task), Expert(task)
    assert one_step_advantage(task, expert, state, expert.act(state)) == 1
    assert one_step_advantage(task, expert, state, "gibberish") == 0


def test_evaluate_appends_and_resumes(tmp_path):
    out = tmp_path / "episodes.csv"
    evaluate(lambda: RandomAgent(seed=1), "random", "none", [0, 1], 2, out, ENV)
    rows = list(csv.DictReader(out.open()))
    assert [(r["task_seed"], r["config"]) for r in rows] == [("0", "0"), ("0", "1"), ("1", "0"), ("1", "1")]

    def fail():
        raise AssertionError("nothing is left to run, so no agent should be built")

    evaluate(fail, "random", "none", [0, 1], 2, out, ENV)
    evaluate(lambda: RandomAgent(seed=1), "random", "none", [0, 1, 2], 2, out, ENV)
    assert len(list(csv.DictReader(out.open()))) == 6


def test_an_eval_killed_before_its_first_episode_resumes(tmp_path):
    out = tmp_path / "episodes.csv"
    out.touch()  # what a kill before the buffered header reached the disk left
    evaluate(lambda: RandomAgent(seed=1), "random", "none", [0], 1, out, ENV)
    rows = list(csv.DictReader(out.open()))
    assert [(r["method"], r["task_seed"]) for r in rows] == [("random", "0")]


def episodes_in(path):
    return [(int(r["task_seed"]), int(r["config"])) for r in csv.DictReader(path.open())]


def test_a_share_skips_the_finished_episodes_and_writes_its_part(tmp_path):
    out = tmp_path / "episodes.csv"
    evaluate(lambda: RandomAgent(seed=1), "random", "none", [0], 1, out, ENV)
    part = evaluate(lambda: RandomAgent(seed=1), "random", "none", [0, 1, 2, 3], 1, out, ENV, shard=(0, 2))
    assert part == part_path(out, 0) and episodes_in(part) == [(2, 0)]  # seeds 0 and 2 are its share; 0 is done
    assert episodes_in(out) == [(0, 0)]


def test_parts_merge_once_even_when_a_merge_repeats(tmp_path):
    out = tmp_path / "episodes.csv"
    evaluate(lambda: RandomAgent(seed=1), "random", "none", [0, 1], 1, out, ENV)
    stale = part_path(out, 1)
    stale.write_text(out.read_text())  # a merge killed after appending, before deleting the part
    evaluate(lambda: RandomAgent(seed=1), "random", "none", [0, 1, 2, 3], 1, out, ENV, shard=(1, 2))
    merge_parts(out)
    assert sorted(episodes_in(out)) == [(0, 0), (1, 0), (3, 0)] and not stale.exists()


def test_processes_split_the_episodes_and_merge_them(tmp_path):
    out = tmp_path / "episodes.csv"
    evaluate(partial(RandomAgent, seed=1), "random", "none", [0, 1, 2], 1, out, ENV, processes=2)
    assert sorted(episodes_in(out)) == [(0, 0), (1, 0), (2, 0)]
    assert list(tmp_path.iterdir()) == [out]  # no part left
    with pytest.raises(ValueError, match="processes=0; allowed: >= 1"):
        evaluate(partial(RandomAgent, seed=1), "random", "none", [0], 1, out, ENV, processes=0)


def test_a_file_never_mixes_episodes_of_two_configurations(tmp_path):
    out = tmp_path / "episodes.csv"
    run = partial(evaluate, partial(RandomAgent, seed=1), "random", "none", n_configs=1, out=out, env_config=ENV)
    threshold = {"config": {"trigger": {"threshold": 0.5}}}
    run([0], make_record=lambda: threshold)
    assert json.loads(record_path(out).read_text())["random/none"]["record"] == threshold
    run([0, 1], make_record=lambda: threshold)  # the same configuration resumes
    written = out.read_text()

    with pytest.raises(ValueError, match=r"\(config.trigger.threshold: 0.5 -> 0.4\); move .*episodes.csv aside"):
        run([0, 1, 2], make_record=lambda: {"config": {"trigger": {"threshold": 0.4}}})
    assert out.read_text() == written  # nothing run, nothing lost
    run([0, 1], make_record=lambda: {"config": {}})  # a record without the fields it ran with differs in none

    record_path(out).unlink()
    with pytest.raises(ValueError, match="no record"):
        run([0, 1, 2], make_record=lambda: threshold)


def test_a_finished_file_of_other_models_stops_the_evaluation_naming_the_file_and_the_fields(tmp_path):
    out = tmp_path / "episodes.csv"
    run = partial(evaluate, partial(RandomAgent, seed=1), "random", "none", [0], 1, out, ENV)
    run(make_record=lambda: {"weights": {"pretrain": "old"}})
    written = out.read_bytes()
    with pytest.raises(ValueError, match=rf"{out}: .*\(weights.pretrain: 'old' -> 'new'\); move {out} aside"):
        run(make_record=lambda: {"weights": {"pretrain": "new"}})  # nothing left to run, yet another record
    assert out.read_bytes() == written
    run()  # without a record, nothing is checked


def test_a_corrupt_record_of_a_finished_file_stops_the_evaluation_naming_it(tmp_path):
    out = tmp_path / "episodes.csv"
    run = partial(evaluate, partial(RandomAgent, seed=1), "random", "none", n_configs=1, out=out, env_config=ENV,
                  make_record=lambda: {"config": {}})
    run([0])
    record_path(out).write_text("{oops")
    for seeds in ([0], [0, 1]):  # nothing left to run, or one episode more
        with pytest.raises(ValueError, match="episodes.run.json is not valid JSON"):
            run(seeds)


def test_an_agent_that_cannot_be_built_leaves_no_record(tmp_path):
    def unavailable():
        raise RuntimeError("no endpoint")

    out = tmp_path / "episodes.csv"
    with pytest.raises(RuntimeError, match="no endpoint"):
        evaluate(unavailable, "zero_shot", "none", [0], 1, out, ENV, make_record=lambda: {"config": {}})
    assert not record_path(out).exists()


def test_a_foreign_csv_is_refused(tmp_path):
    out = tmp_path / "other.csv"
    out.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="missing columns"):
        evaluate(lambda: RandomAgent(), "random", "none", [0], 1, out, ENV)


class OracleAgent:
    """Acts as the expert through the simulator's state (to check the harness's counts)."""

    def act(self, obs, history):
        action = Expert(obs["task"]).act(obs["state"])
        return action, {"proposed": action}


def test_an_expert_episode_is_all_optimal_steps_from_the_proposal():
    row = run_episode(OracleAgent(), generate_task(4), ENV)
    assert row["success"] == 1 and row["optimal_steps"] == row["steps"] == row["optimal_from_proposal"]


def test_a_torn_last_row_is_rerun_and_nothing_is_appended_to_it(tmp_path):
    out = tmp_path / "episodes.csv"
    evaluate(partial(RandomAgent, seed=1), "random", "none", [0, 1], 1, out, ENV)
    whole = out.read_bytes()
    out.write_bytes(whole[: whole.rindex(b",", 0, whole.rindex(b"[")) - 3])  # cut inside the last row
    evaluate(partial(RandomAgent, seed=1), "random", "none", [0, 1, 2], 1, out, ENV)
    assert episodes_in(out) == [(0, 0), (1, 0), (2, 0)]  # seed 1 ran again, after the whole rows
    assert out.read_bytes().startswith(whole[: whole.index(b"random,none,1,")])


def test_wrong_episode_lists_are_errors_naming_the_value(tmp_path):
    out = tmp_path / "episodes.csv"
    run = partial(evaluate, partial(RandomAgent, seed=1), "random", "none", out=out, env_config=ENV)
    with pytest.raises(ValueError, match="task seeds 3 are listed more than once; allowed: each seed once"):
        run([3, 4, 3], 1)
    with pytest.raises(ValueError, match="no task seeds to evaluate"):
        run([], 1)
    with pytest.raises(ValueError, match="n_configs=0; allowed: >= 1"):
        run([3], 0)
    with pytest.raises(ValueError, match="processes=1.5; allowed: an integer"):
        run([3], 1, processes=1.5)
    assert not out.exists()


KILLED_PARENT = """
import os, sys, time
from functools import partial
from pathlib import Path
from vgmr.agents import RandomAgent
from vgmr.config import EnvConfig
from vgmr.evaluation.harness import evaluate

class SlowAgent(RandomAgent):
    def __init__(self, pids):
        super().__init__(seed=1)
        open(os.path.join(pids, str(os.getpid())), "w").close()

    def act(self, obs, history):
        time.sleep(0.2)
        return super().act(obs, history)

if __name__ == "__main__":
    out, pids = sys.argv[1], sys.argv[2]
    evaluate(partial(SlowAgent, pids), "random", "none", list(range(12)), 1, out, EnvConfig(image_size=32, max_steps=3),
             processes=2)
"""


def alive(pid):
    """Running, not merely a zombie that nobody reaped. Every thread counts: a killed process's
    main thread turns zombie before its other threads have exited and closed its files (and locks)."""
    states = []
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        with contextlib.suppress(FileNotFoundError):
            states.append(stat.read_text().rsplit(")", 1)[1].split()[0])
    return any(state not in "ZX" for state in states)


@pytest.mark.slow
def test_workers_end_with_their_killed_parent_and_a_rerun_loses_nothing(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    script, out, pids = tmp_path / "run.py", tmp_path / "episodes.csv", tmp_path / "pids"
    script.write_text(KILLED_PARENT)
    pids.mkdir()
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    parent = subprocess.Popen([sys.executable, str(script), str(out), str(pids)], env=environment)
    deadline = time.monotonic() + 300
    while not all(part_path(out, i).exists() and episodes_in(part_path(out, i)) for i in range(2)):
        assert time.monotonic() < deadline and parent.poll() is None, "the workers wrote no episodes"
        time.sleep(0.2)
    workers = [int(p.name) for p in pids.iterdir()]
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 10
    while any(alive(pid) for pid in workers):
        assert time.monotonic() < deadline, f"workers {workers} outlived their parent"
        time.sleep(0.2)
    evaluate(partial(RandomAgent, seed=1), "random", "none", list(range(12)), 1, out, ENV)
    assert sorted(episodes_in(out)) == [(seed, 0) for seed in range(12)]  # each episode once, none lost
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episodes.csv", "pids", "run.py"]
