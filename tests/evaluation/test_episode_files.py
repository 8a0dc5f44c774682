import errno
import fcntl
import os

import pytest

from vgmr.errors import InputError
from vgmr.evaluation import episode_files
from vgmr.evaluation.episode_files import COLUMNS, appending, merge_parts, part_path, read_rows


def row(seed, sec="1.5", **extra):
    return {**dict.fromkeys(COLUMNS, 0), "method": "random", "dynamics": "none", "task_seed": seed,
            "sec_per_step": sec, "revisions": '[{"step": 0}]', **extra}


def seeds_in(path):
    return [int(r["task_seed"]) for r in read_rows(path)]


def test_rows_are_whole_lines_and_a_torn_last_row_is_dropped_before_the_next_append(tmp_path, capsys):
    out = tmp_path / "episodes.csv"
    with appending(out) as write:
        write(row(0))
        write(row(1, sec="1.39191"))
    whole = out.read_bytes()
    out.write_bytes(whole[: whole.rindex(b"1.39191") + len(b"1.39191")])  # the disk filled mid-row
    assert seeds_in(out) == [0]  # a reader leaves the torn row out: its episode runs again
    with appending(out) as write:
        write(row(2))
    assert seeds_in(out) == [0, 2] and b"1.39191random" not in out.read_bytes()
    assert "dropped a torn last row" in capsys.readouterr().out


@pytest.mark.parametrize("tail", [b"random,none,3,0,0,0,abc,0,0,0,0,0,[]\r\n", b"\x00\x00\x00\x00", b"met"])
def test_an_unparsable_last_row_or_a_torn_header_is_dropped(tmp_path, tail):
    out = tmp_path / "episodes.csv"
    if tail != b"met":
        with appending(out) as write:
            write(row(0))
    out.write_bytes(out.read_bytes() + tail if out.exists() else tail)
    with appending(out) as write:
        write(row(4))
    assert seeds_in(out) == ([0, 4] if tail != b"met" else [4])


def test_a_damaged_row_before_the_last_is_an_error_naming_the_line(tmp_path):
    out = tmp_path / "episodes.csv"
    with appending(out) as write:
        for seed in range(3):
            write(row(seed))
    lines = out.read_bytes().splitlines(keepends=True)
    lines[2] = lines[2].replace(b"1.5", b"1.5random")  # what appending after a torn row used to make
    out.write_bytes(b"".join(lines))
    with pytest.raises(InputError, match=rf"{out}:3: a damaged episode row before the last one; delete that line"):
        read_rows(out)


def test_a_full_disk_leaves_whole_rows_and_names_the_file(tmp_path, monkeypatch):
    out = tmp_path / "episodes.csv"
    real = os.write

    def half_then_full(fd, data):  # what a disk that fills mid-row does: a short write
        return real(fd, data[: len(data) // 2]) if b"random,none,1," in data else real(fd, data)

    monkeypatch.setattr(episode_files.os, "write", half_then_full)
    with pytest.raises(OSError) as raised, appending(out) as write:
        write(row(0))
        write(row(1))
    assert raised.value.errno == errno.ENOSPC and raised.value.filename == str(out)
    assert out.read_bytes().endswith(b"\n") and seeds_in(out) == [0]  # the cut row was taken back


def test_a_part_that_a_live_writer_holds_is_not_merged(tmp_path):
    out = tmp_path / "episodes.csv"
    part = part_path(out, 1)
    with appending(part) as write:
        write(row(7))
        with pytest.raises(InputError, match=rf"{part} is being written by another running evaluation "
                                             rf"\(pid {os.getpid()}\); wait for it to end"):
            merge_parts(out)
        assert part.exists() and not out.exists()  # nothing merged, nothing deleted
    merge_parts(out)  # its writer is gone: the part merges
    assert seeds_in(out) == [7] and not part.exists()


def test_two_writers_never_share_a_file(tmp_path):
    out = tmp_path / "episodes.csv"
    with appending(out):
        with pytest.raises(InputError, match="being written by another running evaluation"):
            with appending(out):
                pass
    fd = os.open(out, os.O_RDONLY)
    try:  # the lock went with its writer
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    finally:
        os.close(fd)
