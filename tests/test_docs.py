from pathlib import Path

from vgmr.data import KINDS, describe


def test_the_documented_dataset_columns_match_the_schema():
    text = (Path(__file__).parents[1] / "docs" / "data.md").read_text()
    for kind in KINDS:
        assert describe(kind) in text, f"docs/data.md is out of date for {kind!r}: regenerate it (see its header)"
