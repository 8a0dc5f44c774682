import json

import pandas as pd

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
    axis = figures.advantage_histogram({"ours": episodes}).axes[0]
    labels = [text.get_text() for text in axis.get_legend().get_texts()]
    assert sorted(labels) == ["ours: mean -0.50, 50.0 % of steps revised", "paper, ours: mean 0.52"]
    assert axis.get_title() == "ours: 1 episodes"
