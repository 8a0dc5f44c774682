import math

import pandas as pd
import pytest

from vgmr.evaluation.summary import summarize, wilson_interval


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
