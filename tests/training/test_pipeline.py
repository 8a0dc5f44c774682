"""The whole training pipeline at smoke scale: every stage runs, resumes and is skipped when up to date."""

import json
import shutil

import pytest
import torch
from safetensors.torch import load_file

from vgmr.agents.catalogue import agent_record
from vgmr.config import load_config
from vgmr.data import DataError, ImageDataset, load_manifest
from vgmr.models import RefusalGate
from vgmr.models.common import CONFIG_FILE
from vgmr.models.perception import HEAD_FILE
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import STAGES, Pipeline
from vgmr.training.policy import seeded_share


def test_every_stage_leaves_its_output_with_config_and_revision(trained):
    for name in ("vision", "pretrain", "posttrain", "reflectvlm", "critic", "trigger", "dynamics", "validity",
                 "gate_perception"):
        done = json.loads((trained.checkpoint(name) / "done.json").read_text())
        assert done["config"]["scale"] == "smoke" and done["git_revision"]
        assert (trained.checkpoint(name) / "best").is_dir() and (trained.checkpoint(name) / "metrics.csv").exists()
    for name in ("demos", "perception", "rollouts", "validity", "gate_boards"):
        assert (trained.data_dir(name) / "manifest.json").exists()


def test_a_second_run_skips_every_stage(trained):
    outputs = sorted(p for p in trained.root.rglob("*") if p.is_file())
    stamps = {p: p.stat().st_mtime_ns for p in outputs}
    for stage in STAGES:
        trained.run(stage)
    assert sorted(p for p in trained.root.rglob("*") if p.is_file()) == outputs
    assert {p: p.stat().st_mtime_ns for p in outputs} == stamps  # nothing rewritten


def test_inference_settings_retrain_nothing_and_reach_the_loaded_models(trained):
    outputs = sorted(p for p in trained.root.rglob("*") if p.is_file())
    stamps = {p: p.stat().st_mtime_ns for p in outputs}
    config = load_config("smoke", trigger__threshold=0.9, vlm__num_candidates=2, validity__threshold=0.7,
                         validity__insert_threshold=0.6, dynamics__gate_refusals=True,
                         dynamics__num_inference_steps=2, dynamics__guidance_scale=3.0, dynamics__dtype="bfloat16")
    retuned = Pipeline(config, results=trained.root.parent)
    for stage in STAGES:
        retuned.run(stage)
    assert {p: p.stat().st_mtime_ns for p in outputs} == stamps  # nothing retrained
    assert json.loads((trained.checkpoint("dynamics") / "best" / CONFIG_FILE).read_text())["dtype"] == "float32"
    gated = retuned.load_dynamics()
    assert isinstance(gated, RefusalGate) and gated.validity.config.threshold == 0.7
    assert gated.validity.config.insert_threshold == 0.6 and gated.perception is not None  # it decides insertions
    assert set(agent_record("ours", "diffusion", retuned.store)["models"]) >= {"validity", "gate_perception"}
    gate_head = load_file(str(trained.checkpoint("gate_perception") / "best" / HEAD_FILE))
    assert all(torch.equal(gated.perception.head.state_dict()[name], value) for name, value in gate_head.items())
    assert not isinstance(Pipeline(load_config("smoke", dynamics__gate_refusals=False), trained.root.parent)
                          .load_dynamics(), RefusalGate)
    dynamics = gated.dynamics
    assert (dynamics.config.num_inference_steps, dynamics.config.guidance_scale) == (2, 3.0)
    assert dynamics.unet.dtype == torch.bfloat16  # trained float32 (above), sampled in the run's dtype
    assert retuned.load_policy("posttrain").config.num_candidates == 2
    assert retuned.load_trigger().config.threshold == 0.9


def test_a_stage_with_missing_input_names_the_file(tmp_path):
    pipeline = Pipeline(load_config("smoke"), results=tmp_path)
    with pytest.raises(DataError, match="manifest"):
        pipeline.run("pretrain")
    with pytest.raises(FileNotFoundError, match="pretrain/done.json"):
        pipeline.run("rollouts")
    with pytest.raises(ValueError, match="unknown stage 'fly'"):
        pipeline.run("fly")


def test_the_eval_command_runs_a_method_on_the_trained_checkpoints(trained, tmp_path):
    import csv

    from vgmr.cli import main

    seeds = tmp_path / "seeds.txt"
    seeds.write_text("1000003\n1000007\n")
    out = tmp_path / "episodes.csv"
    args = ["eval", "--scale", "smoke", "--results", str(trained.root.parent), "--task-seeds", str(seeds),
            "--out", str(out), "--set", "env__max_steps=3"]
    assert main([*args, "--method", "ours", "--dynamics", "sim", "--processes", "2"]) == 0
    rows = list(csv.DictReader(out.open()))
    assert [(r["method"], r["dynamics"], int(r["steps"])) for r in rows] == [("ours", "sim", 3)] * 2
    assert sorted(int(r["task_seed"]) for r in rows) == [1000003, 1000007]  # one a process, merged
    with pytest.raises(SystemExit, match="imagines futures: --dynamics must be one of sim, diffusion"):
        main([*args, "--method", "reflectvlm"])


def test_an_agent_s_record_names_the_checkpoints_it_loads_and_the_settings_it_reads(trained, monkeypatch):
    from vgmr.agents.catalogue import METHODS, agent_record, build_agent, dynamics_kinds
    from vgmr.models.store import CheckpointStore

    loaded = []
    stage_dir = CheckpointStore.stage_dir
    monkeypatch.setattr(CheckpointStore, "stage_dir", lambda self, name: loaded.append(name) or stage_dir(self, name))
    monkeypatch.setenv("VGMR_ZERO_SHOT_URL", "http://127.0.0.1:9")  # built, never called
    monkeypatch.setenv("VGMR_ZERO_SHOT_MODEL", "any")
    for method in METHODS:  # every entry builds at smoke
        dynamics = dynamics_kinds(method)[-1]
        loaded.clear()
        build_agent(method, dynamics, trained.store)
        assert sorted(agent_record(method, dynamics, trained.store)["models"]) == sorted(set(loaded)), method

    retuned = Pipeline(load_config("smoke", trigger__threshold=0.9), results=trained.root.parent)
    assert agent_record("ours", "sim", retuned.store)["config"]["trigger"]["threshold"] == 0.9
    assert agent_record("ours", "sim", retuned.store) != agent_record("ours", "sim", trained.store)
    assert agent_record("bc", "none", retuned.store) == agent_record("bc", "none", trained.store)
    # the record holds the planner the method runs with
    assert agent_record("ours_always_reflect", "sim", trained.store)["config"]["planner"]["use_trigger"] is False
    assert agent_record("ours", "sim", trained.store)["config"]["planner"]["use_trigger"] is True


def test_trigger_data_are_the_post_trained_policy_s_closed_loop_states_on_boards_it_never_trained_on(trained):
    from vgmr.data import read_dataset
    from vgmr.seeds import load_seeds

    rows = read_dataset(trained.data_dir("trigger") / "trigger", "trigger", as_pandas=True)
    data = trained.config.data
    seeds = trained.trigger_seeds()
    assert set(rows["task_seed"]) == set(seeds) and len(seeds) == data.n_trigger_tasks
    assert not set(rows["task_seed"]) & set(load_seeds("train")[: max(data.n_train_tasks, data.n_rollout_tasks)])
    assert not set(rows["task_seed"]) & (set(load_seeds("tuning")) | set(load_seeds("heldout")))
    assert set(rows["label"]) <= {0, 1} and (rows["label"] == (rows["advantage"] == 1)).all()
    assert (rows["equals_expert"] == (rows["proposal"] == rows["expert_action"])).all()
    assert len(rows["hidden"][0]) == trained.config.vlm.text_width
    assert len(rows["log_probs"][0]) == max(trained.config.planner.num_paths, trained.config.planner.beam_width)


def test_the_validate_command_writes_every_model_s_metrics(trained, tmp_path):
    from vgmr.cli import main

    seeds = tmp_path / "seeds.txt"
    seeds.write_text("1900\n")
    assert main(["validate", "--scale", "smoke", "--results", str(trained.root.parent), "--task-seeds", str(seeds),
                 "--limit", "8", "--per-task", "3"]) == 0
    report = json.loads((trained.root / "validation.json").read_text())
    metrics = report["metrics"]
    assert report["git_revision"] and set(metrics) == {"pretrain", "posttrain", "reflectvlm", "closed_loop",
                                                      "describe_pretrain", "describe_posttrain", "vision", "critic",
                                                      "trigger", "dynamics", "trigger_closed_loop"}
    assert all(0 <= value <= 1 for value in metrics["vision"].values() if value == value)  # nan: no blockers
    assert metrics["describe_pretrain"]["n"] == metrics["pretrain"]["n_held"] + metrics["pretrain"]["n_pick"] + \
        metrics["pretrain"]["n_unblock"]
    assert 0 <= metrics["pretrain"]["all"] <= 1 and metrics["critic"]["mae"] >= 0
    closed_loop = metrics["closed_loop"]
    assert 1 <= closed_loop["states"] <= 3  # --per-task states of the one task
    for value in ("oracle", "critic"):
        for futures in ("sim", "diffusion"):
            assert 0 <= closed_loop[f"reflection_{value}_{futures}"]["reflected_optimal"] <= 1
    feedback = closed_loop["feedback_sensitivity"]  # the K plans of each state's search on true futures
    assert feedback["n_plans"] == closed_loop["states"] * trained.config.planner.num_paths
    assert all(0 <= feedback[f"repeat_at_{v:+d}"] <= 1 for v in (trained.config.planner.horizon, 0))
    assert 0 <= metrics["trigger"]["precision"] <= 1 and 0 <= metrics["trigger"]["recall"] <= 1
    trigger = metrics["trigger_closed_loop"]  # every state of the task's closed-loop episode
    assert trigger["tasks"] == 1 and trigger["states"] >= closed_loop["states"]
    assert 0 <= trigger["optimal"]["base_rate"] <= 1 and trigger["optimal"]["bce_constant"] >= 0
    dynamics = metrics["dynamics"]
    assert dynamics["n_futures"] == 8 and 0 < dynamics["psnr_next"] < 100
    assert 0 <= dynamics["sign_agreement_imagined"] <= 1 and 0 <= dynamics["sign_agreement_true"] <= 1


def test_the_closed_loop_diagnostics_read_the_trigger_on_the_episodes_they_play(trained):
    """One play of each episode serves both: the rows are those the trigger's own entry collects."""
    from vgmr.evaluation.imagination import closed_loop_diagnostics
    from vgmr.evaluation.trigger_diagnostics import trigger_closed_loop, trigger_report

    config = trained.config
    metrics, rows = closed_loop_diagnostics(config, str(trained.root.parent), [1900], per_task=2, trigger_rows=True)
    trigger = trained.load_trigger()
    alone = trigger_closed_loop(trained.load_policy("posttrain"), trigger, config, [1900], config.env.max_steps + 1)
    assert 1 <= metrics["states"] <= 2 and len(rows) == alone["states"] >= metrics["states"]
    assert json.dumps(trigger_report(trigger, rows), sort_keys=True) == json.dumps(alone, sort_keys=True)  # NaN too
    assert closed_loop_diagnostics(config, str(trained.root.parent), [1900], per_task=2)[1] == []


def test_the_training_record_lists_every_stage_with_its_time(trained):
    record = json.loads(trained.write_record().read_text())
    assert set(record["stages"]) == {"data/demos", "data/perception", "data/rollouts", "data/trigger",
                                     "data/validity", "data/gate_boards", "vision", "pretrain", "posttrain",
                                     "reflectvlm", "critic", "trigger", "dynamics", "validity", "gate_perception"}
    pretrain = record["stages"]["pretrain"]
    assert pretrain["seconds"] > 0 and len(pretrain["epochs"]) == pretrain["result"]["epochs"] == 2
    assert record["stages"]["data/demos"]["rows"]["demos"] > 0 and record["git_revision"]
    assert pretrain["epochs"][-1]["seconds"] == pretrain["seconds"] and not pretrain["shipped"]


def test_a_run_that_changes_no_stage_leaves_the_training_record_as_it_is(trained):
    path = trained.write_record()
    path.write_text(path.read_text().replace(json.loads(path.read_text())["written_at"], "2000-01-01T00:00:00+00:00"))
    before = path.read_bytes()
    assert trained.write_record() == path and path.read_bytes() == before


def test_the_vision_stage_is_skipped_when_asked_or_when_a_llava_is_loaded(tmp_path):
    for overrides in ({"train_vision__max_epochs": 0}, {"vlm__pretrained_dir": str(tmp_path / "llava")}):
        pipeline = Pipeline(load_config("smoke", data__describe_source="demos", **overrides), results=tmp_path)
        pipeline.run("vision")  # needs no data: it has nothing to do
        pipeline.run("gate_perception")  # nor the gate's head, which is trained further from it
        assert not pipeline.uses_vision_stage()
        assert not pipeline.checkpoint("vision").exists() and not pipeline.data_dir("perception").exists()
        assert not pipeline.checkpoint("gate_perception").exists() and not pipeline.data_dir("gate_boards").exists()


def test_post_training_replays_a_seeded_share_of_the_pre_training_examples(trained):
    def examples_seen(name):
        done = json.loads((trained.checkpoint(name) / "done.json").read_text())
        return done["n_train"] + done["n_val"]

    pretraining, rollouts = examples_seen("pretrain"), load_manifest(trained.data_dir("rollouts"))["rows"]
    replayed = round(trained.config.data.replay_rate * pretraining)
    assert 0 < replayed < pretraining
    assert examples_seen("posttrain") == replayed + rollouts["propose"] + rollouts["reflect"]
    assert examples_seen("reflectvlm") == replayed + rollouts["propose"] + rollouts["reflect_image"]
    share = seeded_share(trained.pretraining_examples(), 0.25, seed=0)
    assert share.indices == seeded_share(trained.pretraining_examples(), 0.25, seed=0).indices
    assert len(set(share.indices)) == len(share.indices) == replayed
    with pytest.raises(ValueError, match="share 1.5; allowed: 0 < rate <= 1"):
        seeded_share(share, 1.5)


def test_describe_examples_come_from_the_vision_stage_s_boards_when_asked(trained):
    def described_rows(pipeline):  # the rows the describe examples are drawn from
        return len(pipeline.pretraining_examples().datasets[1].rows)

    def rows(name):
        return len(ImageDataset(trained.data_dir(name) / "demos", "demos", columns=("task",)))

    demos = Pipeline(load_config("smoke", data__describe_source="demos"), results=trained.root.parent)
    assert described_rows(trained) == rows("perception") != rows("demos") == described_rows(demos)


def test_the_gate_head_is_trained_further_from_the_vision_stage_on_boards_outside_seeds(trained):
    seeds = trained.gate_board_seeds()
    listed = {seed for split in ("train", "tuning", "heldout", "eval") for seed in load_seeds(split)}
    assert len(seeds) == trained.config.data.n_gate_boards and seeds == sorted(seeds) and not listed & set(seeds)
    boards = ImageDataset(trained.data_dir("gate_boards") / "boards", "boards", columns=["task_seed", "step"])
    assert [boards[i]["task_seed"] for i in range(len(boards))] == seeds
    perception_rows = load_manifest(trained.data_dir("perception"))["rows"]["demos"]
    done = json.loads((trained.checkpoint("gate_perception") / "done.json").read_text())
    assert done["n_train"] + done["n_val"] == perception_rows + len(seeds)
    vision, gate = (load_file(str(trained.checkpoint(stage) / "best" / HEAD_FILE))
                    for stage in ("vision", "gate_perception"))
    assert any(not torch.equal(vision[name], gate[name]) for name in vision)  # trained further, not a copy


def test_without_more_boards_the_gate_head_is_trained_further_on_the_vision_stage_s_boards(trained, tmp_path):
    for part in ("data/perception", "checkpoints/vision"):
        shutil.copytree(trained.root / part, tmp_path / "smoke" / part)
    pipeline = Pipeline(load_config("smoke", data__n_gate_boards=0), results=tmp_path)
    pipeline.run("gate_perception")
    done = json.loads((pipeline.checkpoint("gate_perception") / "done.json").read_text())
    assert done["n_train"] + done["n_val"] == load_manifest(trained.data_dir("perception"))["rows"]["demos"]
    assert load_manifest(pipeline.data_dir("gate_boards"))["rows"] == {"boards": 0}
