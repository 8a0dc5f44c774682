import json
import math

import pandas as pd
import pytest

from vgmr.evaluation.summary import (
    mcnemar_exact,
    paired_comparison,
    revision_counts,
    shared_episodes,
    summarize,
    wilson_interval,
)


@pytest.mark.parametrize("wins, n", [(47, 100), (3, 50), (81, 100)])
def test_wilson_interval_matches_scipy(wins, n):
    from scipy.stats import binomtest

    reference = binomtest(wins, n).proportion_ci(method="wilson")
    assert wilson_interval(wins, n) == pytest.approx((reference.low, reference.high), abs=1e-7)


def test_wilson_interval_stays_in_range():
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0) and wilson_interval(10, 10)[1] == pytest.approx(1.0)
    assert all(math.isnan(bound) for bound in wilson_interval(0, 0))  # no episodes, no interval


def test_summary_weights_time_by_steps_and_counts_reflections():
    episodes = pd.DataFrame({
        "method": ["ours", "ours", "bc"], "dynamics": ["sim", "sim", "none"],
        "success": [1, 0, 1], "steps": [10, 30, 20], "sec_per_step": [1.0, 2.0, 0.5],
        "reflections": [5, 5, 0],
    })
    summary = summarize(episodes).set_index("method")
    assert summary.loc["ours", "success_rate"] == 0.5 and summary.loc["ours", "n_episodes"] == 2
    assert summary.loc["ours", "sec_per_step"] == pytest.approx((10 * 1.0 + 30 * 2.0) / 40)
    assert summary.loc["ours", "reflect_rate"] == pytest.approx(10 / 40)
    assert summary.loc["bc", "reflect_rate"] == 0


def test_markdown_table_sets_each_row_beside_the_papers_numbers():
    from vgmr.evaluation.summary import PaperNumbers, markdown_table

    summary = pd.DataFrame([
        {"method": "ours", "dynamics": "sim", "n_episodes": 100, "success_rate": 0.32, "ci_low": 0.2367,
         "ci_high": 0.4166, "sec_per_step": 0.0842, "reflect_rate": 0.0703},
        {"method": "ours", "dynamics": "diffusion", "n_episodes": 50, "success_rate": 0.0, "ci_low": 0.0,
         "ci_high": 0.0714, "sec_per_step": 0.5, "reflect_rate": 0.1},
    ])
    paper = PaperNumbers({("ours", "sim"): 82.8}, {"ours": 10.8})
    lines = markdown_table(summary, paper).splitlines()
    assert lines[0].startswith("| method | dynamics | episodes | success % (95 % CI) | paper % | s / step |")
    assert lines[2] == "| ours | sim | 100 | 32 (24-42) | 82.8 | 0.084 | — | 0.07 |"  # Fig. 4a timed diffusion
    assert lines[3] == "| ours | diffusion | 50 | 0 (0-7) | — | 0.500 | 10.8 | 0.10 |"


def test_vgmr_summary_markdown_prints_the_written_summary_and_rewrites_nothing(tmp_path, capsys):
    from vgmr import cli

    with pytest.raises(SystemExit, match="summary.csv"):
        cli.main(["summary", "--markdown", "--scale", "smoke", "--results", str(tmp_path)])
    path = tmp_path / "smoke" / "summary.csv"
    path.parent.mkdir(parents=True)
    path.write_text("method,dynamics,n_episodes,success_rate,ci_low,ci_high,sec_per_step,reflect_rate\n"
                    "bc,none,10,0.5,0.2366,0.7634,0.03,0.0\n")
    before = path.read_text()
    cli.main(["summary", "--markdown", "--scale", "smoke", "--results", str(tmp_path)])
    assert "| bc | none | 10 | 50 (24-76) | 47.8 | 0.030 | — | 0.00 |" in capsys.readouterr().out
    assert path.read_text() == before


@pytest.mark.parametrize("only_first, only_second, p", [
    (17, 0, 2 / 2 ** 17),  # 1.5e-5: the split of the measurement
    (0, 0, 1.0), (3, 3, 1.0),
    (5, 1, 2 * (1 + 6) / 64),  # 0.21875
    (1, 5, 2 * (1 + 6) / 64),
])
def test_the_exact_mcnemar_p_matches_the_binomial_tail(only_first, only_second, p):
    assert mcnemar_exact(only_first, only_second) == pytest.approx(p)


def test_a_paired_comparison_counts_the_tasks_both_runs_have():
    first = pd.DataFrame({"task_seed": [1, 2, 3, 4, 9], "config": 0, "success": [True, True, False, False, True]})
    second = pd.DataFrame({"task_seed": [1, 2, 3, 4, 7], "config": 0, "success": [True, False, True, False, True]})
    result = paired_comparison(first, second)
    assert (result.n_tasks, result.both, result.only_first, result.only_second, result.neither) == (4, 1, 1, 1, 1)
    assert result.describe("a", "b").startswith("4 shared episodes: a 50%, b 50% (+0 points); only a solves 1")
    with pytest.raises(ValueError, match="share no"):
        paired_comparison(first.assign(config=1), second)
    with pytest.raises(ValueError, match=r"episodes \[\[1, 0\]\] twice"):
        paired_comparison(pd.concat([first, first.head(1)]), second)


def test_shared_episodes_line_up_the_two_runs_on_the_tasks_both_ran():
    first = pd.DataFrame({"task_seed": [3, 1, 2], "config": 0, "steps": [30, 10, 20]})
    second = pd.DataFrame({"task_seed": [2, 3, 5], "config": 0, "steps": [7, 8, 9]})
    a, b = shared_episodes(first, second)
    assert a["task_seed"].tolist() == b["task_seed"].tolist() == [3, 2]
    assert (a["steps"].tolist(), b["steps"].tolist()) == ([30, 20], [8, 7])


def revision(proposed: int, final: int) -> dict:
    return {"step": 0, "proposed": "a", "final": "b", "advantage_proposed": proposed, "advantage_final": final}


def test_revision_counts_tell_fixes_from_breaks():
    episodes = pd.DataFrame({"steps": [10, 30], "revisions": [
        json.dumps([revision(0, 1), revision(-1, 1), revision(1, 0)]),
        json.dumps([revision(1, 1), revision(0, -1)]),
    ]})
    counts = revision_counts(episodes)
    assert (counts.steps, counts.fixed, counts.broken, counts.neither, counts.gained) == (40, 2, 1, 2, 1)
    assert counts.describe("ours") == ("ours: reflection replaced the proposal at 12.5 of 100 steps: fixed 5.0, "
                                       "broke 2.5, neither 5.0; +2.5 steps toward the goal against the proposals'")


def test_the_exact_mcnemar_p_equals_scipys_binomial_test():
    from scipy.stats import binomtest

    for only_first, only_second in ((12, 4), (2, 9), (30, 21)):
        expected = binomtest(only_first, only_first + only_second, 0.5).pvalue
        assert mcnemar_exact(only_first, only_second) == pytest.approx(expected)
