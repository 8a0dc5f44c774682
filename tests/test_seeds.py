import pytest

from vgmr.config import load_config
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
    with pytest.raises(ValueError, match="bad.txt:2: 'seven' is not an integer seed"):
        load_seeds(bad)
