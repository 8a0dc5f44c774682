from pathlib import Path

from vgmr.data import KINDS, describe


def test_the_documented_dataset_columns_match_the_schema():
    text = (Path(__file__).parents[1] / "docs" / "data.md").read_text()
    for kind in KINDS:
        assert describe(kind) in text, f"docs/data.md is out of date for {kind!r}: regenerate it (see its header)"


def test_the_configuration_page_lists_every_field_with_its_docstring():
    from vgmr.config import describe_config

    text = (Path(__file__).parents[1] / "docs" / "configuration.md").read_text()
    assert describe_config() in text, "docs/configuration.md is out of date: regenerate it (see its header)"
