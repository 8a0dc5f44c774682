"""The command line's faults: each ends in one line naming the path or value, and loses nothing."""

import csv
import errno
import json
import os
import re
import signal
import subprocess
import sys

import pytest

from vgmr.cli import main
from vgmr.errors import InputError
from vgmr.evaluation import episode_files

TINY = ["--scale", "smoke", "--set", "env__max_steps=2"]


@pytest.fixture
def eval_args(tmp_path):
    """eval_args(*seeds, extra...) -> the argv of `vgmr eval` of the random floor on those seeds."""
    def build(*seeds, extra=()):
        seed_file, text = tmp_path / "seeds.txt", "".join(f"{seed}\n" for seed in seeds)
        if not seed_file.exists() or seed_file.read_text() != text:  # a rerun of the same command leaves it be
            seed_file.write_text(text)
        return ["eval", "--method", "random", "--task-seeds", str(seed_file), "--out", str(tmp_path / "ep.csv"),
                "--results", str(tmp_path / "results"), *TINY, *extra]
    return build


def one_line(raised) -> str:
    message = str(raised.value.code)
    assert "\n" not in message and "Traceback" not in message
    return message


def seeds_in(path):
    return [int(row["task_seed"]) for row in csv.DictReader(path.open())]


@pytest.mark.parametrize("seeds, extra, message", [
    ((), (), "seeds.txt lists no seeds"),
    ((3, 4, 3), (), r"seeds.txt:3: seed 3 is listed again"),
    ((3,), ("--configs", "0"), r"--configs 0; allowed: >= 1"),
    ((3,), ("--set", "planner__num_paths=abc"), r"planner.num_paths='abc'; allowed: an integer"),
    ((3,), ("--set", "planner__use_trigger=maybe"), r"planner.use_trigger='maybe'; allowed: a boolean"),
    ((3,), ("--set", "train_vision__batch_size=0"), r"train_vision.batch_size=0; allowed: >= 1"),
])
def test_wrong_input_is_one_line_naming_the_value_and_nothing_is_written(tmp_path, eval_args, seeds, extra, message):
    with pytest.raises(SystemExit) as raised:
        main(eval_args(*seeds, extra=extra))
    assert one_line(raised).startswith("vgmr eval: ") and re.search(message, one_line(raised))
    assert not (tmp_path / "ep.csv").exists()


def test_a_seed_file_that_is_a_directory_is_one_line(tmp_path, eval_args):
    args = eval_args(3)
    args[args.index("--task-seeds") + 1] = str(tmp_path)
    with pytest.raises(SystemExit) as raised:
        main(args)
    assert f"seed file {tmp_path}: Is a directory" in one_line(raised)


def test_a_full_disk_mid_run_is_one_line_and_the_rerun_loses_nothing(tmp_path, eval_args, monkeypatch):
    real = os.write
    monkeypatch.setattr(episode_files.os, "write",
                        lambda fd, data: real(fd, data[: len(data) // 2] if b"random,none,5," in data else data))
    with pytest.raises(SystemExit) as raised:
        main(eval_args(4, 5, 6))
    out = tmp_path / "ep.csv"
    assert one_line(raised) == f"vgmr eval: {out}: No space left on device; free some disk space and run the same " \
                               "command again (it resumes)"
    assert seeds_in(out) == [4]
    monkeypatch.undo()  # space freed
    assert main(eval_args(4, 5, 6)) == 0
    assert seeds_in(out) == [4, 5, 6]


def test_a_read_only_folder_is_one_line_and_is_fine_when_everything_is_up_to_date(tmp_path, eval_args, monkeypatch):
    assert main(eval_args(4)) == 0
    before = snapshot(tmp_path)
    real_open = os.open

    def read_only(path, flags, *mode):  # root may write anywhere, so the test refuses writes itself
        if flags & (os.O_WRONLY | os.O_RDWR):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, flags, *mode)

    monkeypatch.setattr(episode_files.os, "open", read_only)
    assert main(eval_args(4)) == 0  # up to date: nothing to write
    assert snapshot(tmp_path) == before
    with pytest.raises(SystemExit) as raised:
        main(eval_args(4, 5))
    assert one_line(raised) == f"vgmr eval: {tmp_path / 'ep.csv'}: Permission denied; make it writable (or " \
                               "readable), or pass another --results / --out"


def snapshot(root):
    """Every file under `root` with its size and modification time: equal snapshots, nothing written."""
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


def test_a_corrupt_run_record_is_one_line_naming_it(tmp_path, eval_args):
    assert main(eval_args(4)) == 0
    (tmp_path / "ep.run.json").write_text('{"random/none": {')
    with pytest.raises(SystemExit) as raised:
        main(eval_args(4, 5))
    assert one_line(raised).startswith(f"vgmr eval: {tmp_path / 'ep.run.json'} is not valid JSON (")


@pytest.mark.parametrize("error", [
    InputError("/r/smoke/checkpoints/critic/state: the training state cannot be read; delete it"),
    OSError(errno.ENOSPC, "No space left on device", "/r/smoke/data/demos/demos/shard-00000.parquet"),
    IsADirectoryError(errno.EISDIR, "Is a directory", "/r/smoke/checkpoints/critic/done.json"),
])
def test_a_stage_that_cannot_read_or_write_a_file_ends_in_one_line_naming_it(tmp_path, monkeypatch, error):
    from vgmr.training.pipeline import Pipeline

    def fail(self, stage):
        raise error

    monkeypatch.setattr(Pipeline, "run", fail)
    with pytest.raises(SystemExit) as raised:
        main(["train", "critic", "--results", str(tmp_path), *TINY])
    assert one_line(raised).startswith("vgmr train: /r/smoke/")


def test_a_reader_that_leaves_early_ends_the_command_quietly():
    # `vgmr ... | head -1`: the pipe's reader is gone before the command writes.
    code = "import sys; from vgmr.errors import in_one_line; sys.exit(in_one_line('x', lambda: print('.') or 0))"
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    child.stdout.close()
    assert child.wait(timeout=60) == 128 + signal.SIGPIPE
    assert child.stderr.read() == b""  # no traceback, and no advice about the disk


def test_a_broken_pipe_to_another_process_is_an_error_not_a_reader_that_left():
    # A worker that died under the command breaks its pipe; the command's own output is still read.
    code = ("import errno, sys; from vgmr.errors import in_one_line; "
            "sys.exit(in_one_line('x', lambda: (_ for _ in ()).throw(BrokenPipeError(errno.EPIPE, 'Broken pipe'))))")
    child = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert child.returncode == 1
    assert child.stderr.decode().strip() == ("x: Broken pipe; a process it wrote to ended early: see its error above, "
                                             "then run the same command again")


def test_a_sigterm_mid_step_keeps_the_steps_time_and_ends_in_one_line(tmp_path):
    # `kill`, or a stopped `make`: the step's time is recorded as interrupted, as after Ctrl-C.
    code = ("import sys, time; from pathlib import Path; from vgmr.errors import in_one_line; "
            "from vgmr.reproduce import StepTimes\n"
            "times = StepTimes(Path(sys.argv[1]), 'smoke')\n"
            "def run():\n"
            "    with times.measure('pretrain'):\n"
            "        print('started', flush=True)\n"
            "        time.sleep(600)\n"
            "sys.exit(in_one_line('vgmr reproduce', run))")
    child = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline() == "started\n"
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=60) == 128 + signal.SIGTERM
    assert child.stderr.read() == "vgmr reproduce: terminated (SIGTERM); the same command resumes\n"
    (record,) = tmp_path.glob("*.json")
    call = json.loads(record.read_text())
    assert call["interrupted"] == ["pretrain"] and call["seconds"]["pretrain"] >= 0


def test_an_up_to_date_stage_writes_nothing_and_the_log_names_the_host_and_each_stages_time(tmp_path, capsys):
    from vgmr.provenance import host

    args = ["train", "demos", "--results", str(tmp_path), "--scale", "smoke", "--set", "data__n_train_tasks=1",
            "--set", "data__n_configs=1", "--set", "env__image_size=32"]
    assert main(args) == 0
    before = snapshot(tmp_path)
    assert main(args) == 0
    assert snapshot(tmp_path) == before
    log = capsys.readouterr().out
    assert f"[smoke] on {host()}" in log and re.search(r"^\[smoke\] stage demos: \d+ s", log, re.M)


def test_vgmr_compare_pairs_two_episode_files_by_task(tmp_path, capsys):
    def episodes(path, successes, reflections=0, revisions="[]"):
        rows = [{**dict.fromkeys(episode_files.COLUMNS, 0), "method": path.stem, "dynamics": "none", "steps": 3,
                 "reflections": reflections, "revisions": revisions, "task_seed": seed, "config": 0,
                 "success": int(success)} for seed, success in enumerate(successes, 1)]
        with path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=episode_files.COLUMNS)
            writer.writeheader()
            writer.writerows(rows)

    first, second = tmp_path / "ours.csv", tmp_path / "bc.csv"
    episodes(first, [True, True, False])
    episodes(second, [False, False, False])
    assert main(["compare", str(first), str(second)]) == 0
    assert capsys.readouterr().out.strip() == ("3 shared episodes: ours 67%, bc 0% (+67 points); only ours solves 2, "
                                               "only bc 0, both 0, neither 1; exact McNemar p = 0.5")
    (tmp_path / "archive").mkdir()
    episodes(tmp_path / "archive" / "ours.csv", [False, True, False])
    assert main(["compare", str(tmp_path / "archive" / "ours.csv"), str(first)]) == 0
    assert capsys.readouterr().out.startswith(f"3 shared episodes: archive/ours 33%, {tmp_path.name}/ours 67%")
    revised = json.dumps([{"step": 0, "proposed": "a", "final": "b", "advantage_proposed": 0, "advantage_final": 1}])
    episodes(first, [True, True, False], reflections=2, revisions=revised)
    assert main(["compare", str(first), str(second)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[1:] == [
        "ours: reflection replaced the proposal at 33.3 of 100 steps: fixed 33.3, broke 0.0, neither 0.0; +33.3 steps "
        "toward the goal against the proposals'"]
    with pytest.raises(SystemExit, match="vgmr compare: no episode file .*missing.csv"):
        main(["compare", str(first), str(tmp_path / "missing.csv")])
    (tmp_path / "other.csv").write_text("task_seed,config,success\n1,0,True\n")
    with pytest.raises(SystemExit, match="vgmr compare: .*other.csv: not an episode file"):
        main(["compare", str(first), str(tmp_path / "other.csv")])
