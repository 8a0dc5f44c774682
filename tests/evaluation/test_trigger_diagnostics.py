import dataclasses
import math

import numpy as np
import pytest
import torch

from vgmr.config import load_config
from vgmr.env import AssemblyEnv, Expert, generate_task
from vgmr.evaluation.harness import one_step_advantage
from vgmr.evaluation.trigger_diagnostics import (
    LABELS,
    auroc,
    bce,
    collect_trigger_states,
    constant_bce,
    diagnose,
    proposal_states,
    read_trigger_states,
    reliability,
    score_report,
    table,
    threshold_table,
    trigger_closed_loop,
    trigger_confidences,
)
from vgmr.models import Trigger, VLMPolicy


def test_auroc_of_known_rankings():
    assert auroc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert auroc([0.9, 0.8, 0.2, 0.1], [0, 0, 1, 1]) == 0.0
    assert auroc([0.5] * 4, [0, 1, 0, 1]) == 0.5  # ties count a half
    # 3 of the 4 (positive, negative) pairs ordered right: 0.35 < 0.4
    assert auroc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == 0.75
    assert auroc([0.1, 0.4, 0.4, 0.8], [0, 0, 1, 1]) == 0.875  # one tied pair: a half
    assert math.isnan(auroc([0.1, 0.2], [1, 1]))


def test_bce_and_the_constant_predictor():
    assert bce([0.5, 0.5], [1, 0]) == pytest.approx(math.log(2))
    assert bce([0.9, 0.2], [1, 0]) == pytest.approx(-(math.log(0.9) + math.log(0.8)) / 2)
    assert constant_bce([1, 1, 0, 0]) == pytest.approx(math.log(2))  # the entropy of the labels
    base = 0.25
    assert constant_bce([1, 0, 0, 0]) == pytest.approx(-(base * math.log(base) + (1 - base) * math.log(1 - base)))


def test_reliability_bins_give_mean_confidence_and_observed_share_with_an_interval():
    rows = reliability([0.05, 0.15, 0.12, 0.95, 1.0], [0, 1, 0, 1, 1], bins=10)
    assert [(r["low"], r["observed_n"]) for r in rows] == [(0.0, 1), (0.1, 2), (0.9, 2)]  # empty bins left out
    assert rows[1]["mean_confidence"] == pytest.approx(0.135) and rows[1]["observed_rate"] == 0.5
    assert rows[2]["observed_rate"] == 1.0 and rows[2]["observed_ci_low"] < 1.0 == rows[2]["observed_ci_high"]


def test_per_threshold_the_reflect_rate_and_the_non_optimal_proposals_sent_to_reflection():
    probs, labels = [0.1, 0.3, 0.6, 0.9], [0, 1, 0, 1]
    rows = {r["threshold"]: r for r in threshold_table(probs, labels, thresholds=(0.2, 0.5, 0.7, 1.0))}
    assert [rows[t]["reflect"]["rate"] for t in (0.2, 0.5, 0.7, 1.0)] == [0.25, 0.5, 0.75, 1.0]
    assert [rows[t]["negatives_reflected"]["rate"] for t in (0.2, 0.5, 0.7, 1.0)] == [0.5, 0.5, 1.0, 1.0]
    assert [rows[t]["positives_reflected"]["rate"] for t in (0.2, 0.5, 0.7, 1.0)] == [0.0, 0.5, 0.5, 1.0]
    assert rows[0.5]["reflect"]["n"] == 4 and rows[0.5]["negatives_reflected"]["n"] == 2
    report = score_report(probs, labels, thresholds=(0.5,))
    assert report["base_rate"] == 0.5 and report["bce_constant"] == pytest.approx(math.log(2))
    assert report["auroc"] == 0.75 and len(report["thresholds"]) == 1


@pytest.fixture(scope="module")
def smoke():
    cfg = load_config("smoke")
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, max_steps=5))
    return cfg, VLMPolicy(cfg.vlm, seed=0)


def test_each_closed_loop_state_is_labelled_by_the_simulator(smoke):
    cfg, policy = smoke
    rows = proposal_states(policy, 0, cfg, per_task=10)
    assert 1 <= len(rows) <= cfg.env.max_steps
    task = generate_task(0, level=cfg.env.level)
    width = max(cfg.planner.num_paths, cfg.planner.beam_width)
    for row in rows:
        assert row["hidden"].shape == (cfg.vlm.text_width,) and len(row["log_probs"]) == width
        assert row["log_probs"] == sorted(row["log_probs"], reverse=True)
        assert row["optimal"] == int(row["advantage"] == 1) and row["equals_expert"] == int(
            row["proposal"] == row["expert_action"])
        assert row["decision"] in ("held", "pick", "unblock") and row["task_seed"] == 0
    first = rows[0]  # the initial state: the label is the rules' verdict on the proposal there
    env = AssemblyEnv(task, config=cfg.env)
    env.reset(seed=0)
    assert first["step"] == 0
    assert first["advantage"] == one_step_advantage(task, Expert(task), env.get_state(), first["proposal"])
    env.close()


def test_the_entry_scores_a_trigger_against_both_labels_and_prints_them(smoke):
    cfg, policy = smoke
    for inputs in ("hidden", "confidence", "hidden+confidence"):
        trigger = Trigger(dataclasses.replace(cfg.trigger, inputs=inputs), seed=0)
        metrics = trigger_closed_loop(policy, trigger, cfg, [0, 1], per_task=3, thresholds=(0.3, 0.5))
        assert metrics["inputs"] == inputs and metrics["tasks"] == 2 and 2 <= metrics["states"] <= 6
        for label in LABELS:
            m = metrics[label]
            assert m["n"] == metrics["states"] and 0 <= m["base_rate"] <= 1 and m["bce"] > 0
            assert [r["threshold"] for r in m["thresholds"]] == [0.3, 0.5]
        lines = table(metrics)
        assert "base rate" in lines[1] and len(lines) == 5 + 2


def test_diagnose_reads_the_rows_a_trigger_scores(smoke):
    cfg, _ = smoke
    rows = [{"task_seed": s, "hidden": np.zeros(cfg.vlm.text_width, np.float32), "log_probs": [lp, -3.0],
             "optimal": y, "equals_expert": y} for s, (lp, y) in enumerate([(-0.1, 1), (-2.0, 0), (-0.5, 1)])]
    trigger = Trigger(dataclasses.replace(cfg.trigger, inputs="confidence"), seed=0)
    with torch.no_grad():  # p rises with the log-probability alone
        trigger.net[0].weight.zero_()
        trigger.net[0].weight[0, 0] = 1.0
        trigger.net[0].bias.fill_(5.0)
        trigger.net[2].weight.zero_()
        trigger.net[2].weight[0, 0] = 1.0
        trigger.net[2].bias.fill_(-4.0)
    confidences = trigger_confidences(trigger, rows)
    assert confidences.shape == (3,) and confidences[0] > confidences[2] > confidences[1]
    result = diagnose(rows, confidences, thresholds=(0.5,))
    assert result["optimal"]["auroc"] == 1.0 == result["optimal"]["auroc_log_prob"]


def test_collected_states_are_stored_read_back_and_resumed(smoke, tmp_path):
    cfg, policy = smoke
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, shard_size=1))
    params = {"policy": "tiny", "seeds": [0, 1]}
    assert collect_trigger_states(policy, [0, 1], cfg, tmp_path, params, max_shards=1) is None  # stopped early
    manifest = collect_trigger_states(policy, [0, 1], cfg, tmp_path, params)
    rows = read_trigger_states(tmp_path / "trigger")
    assert manifest["rows"]["trigger"] == len(rows) >= 2 and {row["task_seed"] for row in rows} == {0, 1}
    fresh = proposal_states(policy, 1, cfg, cfg.env.max_steps + 1)
    stored = [row for row in rows if row["task_seed"] == 1]
    assert [r["proposal"] for r in stored] == [r["proposal"] for r in fresh]
    assert [r["optimal"] for r in stored] == [r["optimal"] for r in fresh]
    np.testing.assert_allclose(stored[0]["hidden"], fresh[0]["hidden"], atol=1e-5)
