import json

import pandas as pd
import pytest

from vgmr.evaluation.episode_files import COLUMNS
from vgmr.evaluation.threshold import choose_threshold, choose_threshold_from_files, threshold_runs


def episodes(successes: list[int], reflections: int, steps: int = 10, seconds: float = 1.0) -> pd.DataFrame:
    """One episode a task (seeds 0..n-1) with these successes, each of `steps` steps, `reflections` of them
    reflecting."""
    rows = [{"method": "ours", "dynamics": "sim", "task_seed": seed, "config": 0, "success": won, "steps": steps,
             "sec_per_step": seconds, "reflections": reflections, "invalid_actions": 0, "fallbacks": 0,
             "optimal_steps": 0, "optimal_from_proposal": 0, "revisions": "[]"} for seed, won in enumerate(successes)]
    return pd.DataFrame(rows, columns=list(COLUMNS))


ALWAYS = episodes([1] * 60 + [0] * 40, reflections=10)  # 60 %, every step reflects


def test_the_lowest_reflect_rate_within_three_points_of_always_reflecting():
    runs = {0.3: episodes([1] * 50 + [0] * 50, 2),  # 50 %: too far below 60 %
            0.5: episodes([1] * 57 + [0] * 43, 4),  # 57 %: exactly 3 points below, reflects on 40 %
            0.7: episodes([1] * 61 + [0] * 39, 7)}
    choice = choose_threshold(runs, ALWAYS)
    assert choice.threshold == 0.5
    table = choice.table.set_index("threshold")
    assert table.loc[0.5, "reflect_rate"] == 0.4 and table.loc["always", "reflect_rate"] == 1.0
    assert list(table["within_margin"]) == [False, True, True, True]
    assert "within 3 points of reflecting on every step (60 % on 100 episodes)" in choice.rule


def test_ties_go_to_the_higher_success_then_the_higher_threshold_and_none_may_qualify():
    same = {0.4: episodes([1] * 58 + [0] * 42, 3), 0.6: episodes([1] * 59 + [0] * 41, 3)}
    assert choose_threshold(same, ALWAYS).threshold == 0.6
    twins = {0.4: episodes([1] * 59 + [0] * 41, 3), 0.6: episodes([1] * 59 + [0] * 41, 3)}
    assert choose_threshold(twins, ALWAYS).threshold == 0.6
    far = choose_threshold({0.5: episodes([1] * 40 + [0] * 60, 1)}, ALWAYS)
    assert far.threshold is None and "no threshold is within it" in far.rule


def test_runs_must_hold_the_same_tasks():
    with pytest.raises(ValueError, match="other tasks than the always-reflect run"):
        choose_threshold({0.5: episodes([1] * 10, 1)}, ALWAYS)
    with pytest.raises(ValueError, match="no runs"):
        choose_threshold({}, ALWAYS)


def write_run(path, frame, threshold=None, use_trigger=True):
    frame.to_csv(path, index=False)
    config = {"planner": {"use_trigger": use_trigger}, **({"trigger": {"threshold": threshold}} if threshold else {})}
    path.with_name(f"{path.stem}.run.json").write_text(json.dumps({"ours/sim": {"record": {"config": config}}}))
    return path


def test_the_thresholds_come_from_the_run_records_beside_the_episode_files(tmp_path):
    low = write_run(tmp_path / "low.csv", episodes([1] * 57 + [0] * 43, 4), threshold=0.5)
    high = write_run(tmp_path / "high.csv", episodes([1] * 61 + [0] * 39, 7), threshold=0.7)
    always = write_run(tmp_path / "always.csv", ALWAYS, use_trigger=False)
    assert sorted(threshold_runs([low, high])) == [0.5, 0.7]
    assert choose_threshold_from_files([low, high], always).threshold == 0.5
    with pytest.raises(ValueError, match="did not use the trigger"):
        threshold_runs([always])
    with pytest.raises(ValueError, match="a second run at threshold 0.5"):
        threshold_runs([low, write_run(tmp_path / "again.csv", ALWAYS, threshold=0.5)])


def test_vgmr_threshold_prints_the_table_and_the_chosen_threshold(tmp_path, capsys):
    from vgmr.cli import main

    low = write_run(tmp_path / "low.csv", episodes([1] * 57 + [0] * 43, 4), threshold=0.5)
    high = write_run(tmp_path / "high.csv", episodes([1] * 61 + [0] * 39, 7), threshold=0.7)
    always = write_run(tmp_path / "always.csv", ALWAYS, use_trigger=False)
    assert main(["threshold", str(low), str(high), "--always-reflect", str(always)]) == 0
    out = capsys.readouterr().out
    assert out.strip().endswith("chosen threshold: 0.5") and "within 3 points" in out and "always" in out
    with pytest.raises(SystemExit, match="vgmr threshold: no episode file .*missing.csv"):
        main(["threshold", str(tmp_path / "missing.csv"), "--always-reflect", str(always)])
    with pytest.raises(SystemExit, match="vgmr threshold: .*did not use the trigger"):
        main(["threshold", str(always), "--always-reflect", str(always)])
