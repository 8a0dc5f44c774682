import pytest

from vgmr.config import load_config
from vgmr.errors import InputError
from vgmr.seeds import load_seeds


def test_splits_are_disjoint_and_heldout_tasks_are_unused_train_seeds():
    train, evaluation, heldout = load_seeds("train"), load_seeds("eval"), load_seeds("heldout")
    assert len(evaluation) == 100 and len(set(evaluation)) == 100
    assert not set(train) & set(evaluation)
    assert set(heldout) <= set(train)
    used = set(train[: max(load_config(s).data.n_train_tasks for s in ("smoke", "default", "paper"))])
    assert not used & set(heldout)


def test_a_missing_or_malformed_seed_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="one integer seed a line"):
        load_seeds(tmp_path / "none.txt")
    bad = tmp_path / "bad.txt"
    bad.write_text("1\nseven\n")
    with pytest.raises(ValueError, match="bad.txt:2: 'seven' is not a seed; allowed: a non-negative integer"):
        load_seeds(bad)


@pytest.mark.parametrize("text, message", [
    ("", "lists no seeds"), ("\n  \n", "lists no seeds"), ("-3\n", "'-3' is not a seed"),
    ("4\n5\n4\n", r"seeds.txt:3: seed 4 is listed again \(first on line 1\); allowed: each seed once"),
])
def test_an_empty_file_a_negative_or_a_repeated_seed_is_an_error_naming_it(tmp_path, text, message):
    path = tmp_path / "seeds.txt"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        load_seeds(path)


def test_a_directory_or_a_binary_file_for_a_seed_file_is_an_error_naming_it(tmp_path):
    with pytest.raises(InputError, match=rf"seed file {tmp_path}: Is a directory; .*expected one integer seed"):
        load_seeds(tmp_path)
    binary = tmp_path / "seeds.bin"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match=rf"seed file {binary}: not text"):
        load_seeds(binary)
