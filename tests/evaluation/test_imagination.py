import dataclasses

import numpy as np
import pytest
import torch

from vgmr.config import load_config
from vgmr.env import generate_task
from vgmr.evaluation.imagination import (
    FUTURES,
    PERFECT_GATE,
    changed,
    diagnose_task,
    first_action_batches,
    first_actions,
    policy_steps,
    summarize,
    table,
)
from vgmr.models import Critic, DiffusionDynamics, SimDynamics, VLMPolicy


def test_an_image_changes_when_over_one_percent_of_its_pixels_do():
    before = np.zeros((3, 10, 10, 3), dtype=np.uint8)
    after = before.copy()
    after[1, 0, 0, 0] = 200  # 1 % of the pixels: not over it
    after[2, 0, :2, 1] = 26  # 2 %, each just over the level
    assert changed(before, after).tolist() == [False, False, True]


@pytest.fixture(scope="module")
def smoke():
    cfg = load_config("smoke")
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, max_steps=6))
    return cfg, VLMPolicy(cfg.vlm, seed=0), Critic(cfg.critic, seed=0).eval()


def test_the_policy_s_own_states_are_labelled_by_the_expert(smoke):
    cfg, policy, _ = smoke
    steps = policy_steps(policy, 0, cfg, per_task=4)
    assert 1 <= len(steps) <= 4
    assert [len(s.history) for s in steps] == sorted(len(s.history) for s in steps)  # in the episode's order
    assert all(s.obs["task"] == generate_task(0, level=cfg.env.level) for s in steps)


def test_first_action_batches_are_the_planner_s_first_actions_at_each_seed_s_states_in_order(smoke):
    cfg, policy, _ = smoke
    batches = list(first_action_batches(policy, [1, 0], cfg, per_task=2, width=3))
    expected = policy_steps(policy, 1, cfg, per_task=2) + policy_steps(policy, 0, cfg, per_task=2)
    assert [b.step.obs["task"] for b in batches] == [s.obs["task"] for s in expected]  # seed 1's states first
    assert [b.step.history for b in batches] == [s.history for s in expected]
    for batch in batches:
        assert batch.actions == first_actions(policy, batch.step, 3) and len(batch.actions) == 3
        for stacked, single in ((batch.images, batch.step.obs["image"]), (batch.goals, batch.step.obs["goal_image"])):
            assert stacked.shape == (3, *single.shape) and stacked.dtype == np.uint8
            assert (stacked == single).all()


def test_true_futures_read_as_imagined_ones_when_the_dynamics_are_the_simulator(smoke):
    cfg, policy, critic = smoke
    sim = SimDynamics(image_size=cfg.env.image_size)
    sim.bind(generate_task(0, level=cfg.env.level))
    counts = diagnose_task(0, cfg, {"policy": policy, "critic": critic, "unet": sim, "dynamics": sim}, per_task=3)
    metrics = summarize(counts)
    assert metrics["states"] == counts["states"] >= 1
    assert {k[5:]: v for k, v in counts.items() if k.startswith("unet_")} == \
        {k[6:]: v for k, v in counts.items() if k.startswith("gated_")}
    d, c = metrics["dynamics_gated"], metrics["critic"]
    assert d["n_accepted"] + d["n_refused"] == metrics["states"] * cfg.planner.num_paths
    assert d["n_refused"] == 0 or d["refused_drawn_changed"] == 0  # the simulator draws nothing for a refusal
    assert d["n_accepted"] == 0 or d["accepted_drawn_unchanged"] == 0
    assert c["n_pairs_imagined"] == c["n_pairs_true"]
    assert c["n_pairs_true"] == 0 or c["ranking_imagined"] == c["ranking_true"]
    for key in ("reflection_oracle_sim", "reflection_critic_diffusion"):
        r = metrics[key]
        assert r["reflected_optimal"] - r["proposal_optimal"] == pytest.approx(r["fixed"] - r["broke"])
    feedback = metrics["feedback_sensitivity"]  # read on the plans of the search on true futures
    assert feedback["n_plans"] == metrics["states"] * cfg.planner.num_paths
    plans = metrics["plans"]  # the policy reads the simulator's drawings as the true images they are
    assert plans["n_continuations"] == metrics["states"] * cfg.planner.num_paths * (cfg.planner.horizon - 1)
    assert plans["continuations_agree"] == 1
    assert len(table(metrics)) == 12


def test_behind_a_perfect_gate_the_simulator_s_drawings_value_and_reflect_as_the_simulator(smoke):
    cfg, policy, critic = smoke
    sim = SimDynamics(image_size=cfg.env.image_size)
    sim.bind(generate_task(0, level=cfg.env.level))
    models = {"policy": policy, "critic": critic, "unet": sim, "dynamics": sim}
    counts = diagnose_task(0, cfg, models, per_task=3, futures=(*FUTURES, PERFECT_GATE))
    metrics = summarize(counts)
    for value in ("oracle", "critic"):
        assert metrics[f"reflection_{value}_{PERFECT_GATE}"] == metrics[f"reflection_{value}_sim"]
    perfectly_gated = {k.removeprefix(f"critic_{PERFECT_GATE}_"): v for k, v in counts.items()
                       if k.startswith(f"critic_{PERFECT_GATE}_")}
    assert perfectly_gated["refused_paths"] > 0  # the smoke policy proposes refused actions
    assert perfectly_gated == {k.removeprefix("critic_"): v for k, v in counts.items()
                               if k.startswith("critic_") and not k.startswith(f"critic_{PERFECT_GATE}")}
    assert metrics[f"plans_{PERFECT_GATE}"] == metrics["plans"]
    assert len(table(metrics)) == 17 and sum("perfect gate" in line for line in table(metrics)) == 2
    sim.env.close()


def test_a_task_s_counts_do_not_depend_on_what_ran_before_it(smoke):
    """Diffusion futures draw noise: a task seeds its own, so processes and order change nothing."""
    cfg, policy, critic = smoke
    # predicting the noise, an untrained UNet draws futures that differ with it (the change barely moves)
    dynamics = DiffusionDynamics(dataclasses.replace(cfg.dynamics, prediction_type="epsilon"), seed=0)
    models = {"policy": policy, "critic": critic, "unet": dynamics, "dynamics": dynamics}
    counts = []
    for before in (1, 2):
        torch.manual_seed(before)
        counts.append(diagnose_task(0, cfg, models, per_task=2))
    assert counts[0]["critic_refused_estimate_sum"] != 0 and counts[0] == counts[1]  # the critic reads the noise


def test_both_values_and_the_critic_s_counts_read_one_search_a_state(smoke):
    """The diffusion futures of a state are imagined once: the oracle and the critic reflect on the same
    paths that the critic's ranking reads."""
    cfg, policy, critic = smoke

    class CountingDynamics(DiffusionDynamics):
        calls = 0

        def imagine(self, *args, **kwargs):
            CountingDynamics.calls += 1
            return super().imagine(*args, **kwargs)

    dynamics = CountingDynamics(cfg.dynamics, seed=0)
    counts = diagnose_task(0, cfg, {"policy": policy, "critic": critic, "unet": dynamics, "dynamics": dynamics},
                           per_task=2)
    # a state: its first actions once for the UNet and once behind the gate, then one step a depth of the search
    assert CountingDynamics.calls == counts["states"] * (2 + cfg.planner.horizon)
