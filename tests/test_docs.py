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


ROOT = Path(__file__).parents[1]
TABLE_END = "<!-- end of results table -->"
TABLES = {"results": "vgmr summary --markdown --scale default",
          "results/paper_planner": "vgmr summary --markdown --scale default --results results/paper_planner"}


def test_the_readme_results_tables_are_vgmr_summary_markdown_of_the_committed_summaries():
    import pandas as pd

    from vgmr.evaluation.experiments import PAPER
    from vgmr.evaluation.summary import markdown_table

    text = (ROOT / "README.md").read_text()
    for results, command in TABLES.items():
        start = f"<!-- results table: {command} -->"
        shown = text.split(start, 1)[1].split(TABLE_END, 1)[0].strip()
        expected = markdown_table(pd.read_csv(ROOT / results / "default" / "summary.csv"), PAPER)
        assert shown == expected, f"README's table under {results}/ is out of date: paste `{command}`"


def test_the_readme_stays_one_page_and_the_methods_page_lists_every_method():
    from vgmr.agents.catalogue import METHODS

    assert len((ROOT / "README.md").read_text().splitlines()) <= 250
    text = (ROOT / "docs" / "planner_and_methods.md").read_text()
    assert [name for name in METHODS if f"| `{name}` |" not in text] == []
