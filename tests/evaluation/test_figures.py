import json

import pandas as pd
import pytest

from vgmr.evaluation import figures

ABLATION = ["ours_single_path", "ours_best_of_n", "ours_majority", "ours_w1", "ours"]


def ablation_summary(n_episodes=(50, 50, 50, 50, 100)):
    return pd.DataFrame({"method": ABLATION, "dynamics": "diffusion", "n_episodes": list(n_episodes),
                         "success_rate": 0.3, "ci_low": 0.2, "ci_high": 0.4})


def tick_boxes(figure):
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    return [label.get_window_extent(renderer) for label in figure.axes[0].get_xticklabels()]


def test_the_ablation_tick_labels_do_not_overlap():
    boxes = tick_boxes(figures.success_bars(ablation_summary(), "aggregation ablation"))
    assert len(boxes) == len(ABLATION)
    for left, right in zip(boxes, boxes[1:]):
        assert left.x1 < right.x0, "neighbouring tick labels overlap"


def test_a_success_figure_states_its_episodes_and_interval():
    title = figures.success_bars(ablation_summary(), "ablation").axes[0].get_title()
    assert "50-100 episodes per bar" in title and "95 % Wilson interval" in title


def test_the_early_exit_figure_shows_the_papers_values_beside_the_measured_ones():
    ours = pd.DataFrame({"optimal_steps": [4, 6], "optimal_from_proposal": [3, 3], "success": [True, False]})
    alone = pd.DataFrame({"success": [False, False, True, False]})
    stats, figure = figures.early_exit(ours, alone)
    assert stats["optimal_share_from_proposal"] == 0.6
    assert stats["success_proposal only"] == 0.25 and stats["success_with reflection"] == 0.5
    pie, bars = (axis.get_title() for axis in figure.axes)
    assert "paper: 78.9 %" in pie
    assert "reflection adds +25 points (paper: +18)" in bars and "4 and 2 episodes" in bars


def test_the_advantage_histogram_marks_the_papers_mean():
    episodes = pd.DataFrame({"steps": [4], "revisions": [json.dumps([{"advantage_proposed": -1},
                                                                     {"advantage_proposed": 0}])]})
    figure = figures.advantage_histogram({"ours": episodes})
    labels = [text.get_text() for text in figure.legends[0].get_texts()]
    assert sorted(labels) == ["ours: mean -0.50, 50.0 % of steps revised", "paper, ours: mean 0.52"]
    assert figure.axes[0].get_title() == "ours: 1 episodes"


def revised(counts):
    """One episode of 1000 steps whose revised proposals have these {advantage: count}."""
    revisions = [{"advantage_proposed": a} for a, n in counts.items() for _ in range(n)]
    return pd.DataFrame({"steps": [1000], "revisions": [json.dumps(revisions)]})


def test_the_advantage_histogram_legend_covers_no_bar():
    # the shipped models' counts: ours' tallest bar at 0, ReflectVLM's at +1, beside the paper's line
    runs = {"ours": revised({0: 649, -1: 244, 1: 29}), "reflectvlm": revised({1: 259, 0: 176, -1: 5})}
    figure = figures.advantage_histogram(runs)
    figure.canvas.draw()
    renderer = figure.canvas.get_renderer()
    legends = [*figure.legends, *(axis.get_legend() for axis in figure.axes if axis.get_legend())]
    bars = [bar.get_window_extent(renderer) for axis in figure.axes for bar in axis.patches if bar.get_height() > 0]
    assert bars and not [bar for bar in bars for legend in legends if bar.overlaps(legend.get_window_extent(renderer))]


def test_the_revision_table_gives_the_legends_numbers():
    table = figures.revision_table({"ours": revised({0: 3, -1: 1})})
    assert table.to_dict("records") == [{"method": "ours", "episodes": 1, "steps": 1000, "revised": 4,
                                         "revised_share": 0.004, "mean_advantage": -0.25}]


def seconds_summary():
    return pd.DataFrame({"method": ["mcts", "reflectvlm", "ours", "ours_always_reflect"],
                         "dynamics": ["none", "diffusion", "diffusion", "diffusion"], "n_episodes": 50,
                         "sec_per_step": [1.9, 0.4, 0.2, 0.8]})


def test_the_time_figure_puts_mcts_on_a_log_axis_and_the_ratios_to_reflectvlm_in_their_own_panel():
    seconds, ratios = figures.seconds_bars(seconds_summary()).axes
    assert seconds.get_yscale() == "log"
    assert ratios.get_yscale() == "linear" and "ratio to ReflectVLM" in ratios.get_title()
    measured = [bar.get_height() for bar in ratios.containers[0]]
    paper = [bar.get_height() for bar in ratios.containers[1]]
    assert measured == pytest.approx([1.0, 0.5, 2.0])  # reflectvlm, ours, ours_always_reflect: no MCTS
    assert paper == pytest.approx([1.0, 10.8 / 19.6, 19.1 / 19.6])


def test_the_time_ratios_leave_out_a_dynamics_without_reflectvlm():
    summary = pd.concat([seconds_summary(), pd.DataFrame([{"method": "ours", "dynamics": "sim", "n_episodes": 50,
                                                          "sec_per_step": 0.3}])], ignore_index=True)
    table = figures.step_time_ratios(summary)
    assert list(zip(table["method"], table["dynamics"])) == [("reflectvlm", "diffusion"), ("ours", "diffusion"),
                                                             ("ours_always_reflect", "diffusion")]


def test_the_trigger_figure_shows_reliability_and_the_reflect_rates_per_threshold_with_intervals():
    from vgmr.evaluation.trigger_diagnostics import score_report

    probs, labels = [0.1, 0.2, 0.4, 0.6, 0.7, 0.9, 0.95, 0.3], [0, 0, 1, 0, 1, 1, 1, 0]
    metrics = {"threshold": 0.5, "optimal": score_report(probs, labels, thresholds=(0.25, 0.5, 0.75))}
    figure = figures.trigger_diagnostics_figure({"old": metrics, "new": metrics})
    reliability, rates = figure.axes
    assert "base rate 0.50" in reliability.get_title() and "95 % Wilson" in reliability.get_title()
    labels_shown = [text.get_text() for text in reliability.get_legend().get_texts()]
    assert any("AUROC 0.94" in text and "0.69 constant" in text for text in labels_shown)
    assert len(rates.get_lines()) == 2 * 3  # per trigger: its reflect rate, its non-optimal share, its threshold
    reflect = rates.get_lines()[0].get_ydata()
    assert list(reflect) == [25.0, 50.0, 75.0]  # % of the states below each threshold
    assert len(rates.collections) == 4  # a 95 % band under each line
