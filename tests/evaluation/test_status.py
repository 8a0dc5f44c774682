"""`vgmr status`: models and episode files against the config and models they would run with now."""

import json

from vgmr.agents.catalogue import agent_record
from vgmr.config import ADDED_FIELDS, load_config
from vgmr.evaluation.harness import as_now, record_changes, record_path
from vgmr.evaluation.status import episode_status, report, stage_status
from vgmr.models.store import CheckpointStore


def _finished(store: CheckpointStore, stage: str, trained_config) -> None:
    """A stage's done.json as training writes it: its fingerprint and the config it ran with."""
    out = store.trained_dir(stage)
    out.mkdir(parents=True)
    (out / "done.json").write_text(json.dumps({"fingerprint": stage, "config": trained_config.to_dict()}))


def test_a_stage_is_stale_when_a_section_it_reads_or_a_stage_below_it_changed(tmp_path):
    config = load_config("smoke")
    store = CheckpointStore(config, tmp_path / "results", shipped=tmp_path / "shipped")
    for stage in ("vision", "pretrain", "critic", "trigger"):
        _finished(store, stage, config)
    _finished(store, "dynamics", load_config("smoke", train_dynamics__lr=1e-3))
    status = stage_status(store)
    assert status["vision"] == status["pretrain"] == status["critic"] == "current"
    assert status["dynamics"] == "stale: config train_dynamics changed"
    assert status["posttrain"] == "missing" and status["trigger"] == "stale: posttrain not current"

    # an inference field (the trigger's threshold) or a section the stage does not read changes nothing
    results, shipped = tmp_path / "results", tmp_path / "shipped"
    retuned_config = load_config("smoke", trigger__threshold=0.9, planner__sigma=2.0)
    retuned = CheckpointStore(retuned_config, results, shipped=shipped)
    assert stage_status(retuned)["critic"] == "current"
    horizon = CheckpointStore(load_config("smoke", data__horizon=3), results, shipped=shipped)
    assert stage_status(horizon)["vision"].startswith("stale: config data.horizon")
    assert stage_status(horizon)["pretrain"].endswith("vision not current")


def test_a_record_made_before_a_field_was_added_was_made_with_its_added_value(tmp_path):
    older = load_config("smoke").to_dict()
    del older["data"]["n_validity_configs"]  # validity models trained before the field existed
    for configs, expected in ((ADDED_FIELDS["data.n_validity_configs"], "current"),
                              (1, "stale: config data.n_validity_configs changed")):
        store = CheckpointStore(load_config("smoke", data__n_validity_configs=configs), tmp_path / str(configs),
                                shipped=tmp_path / "shipped")
        out = store.trained_dir("validity")
        out.mkdir(parents=True)
        (out / "done.json").write_text(json.dumps({"fingerprint": "validity", "config": older}))
        assert stage_status(store)["validity"] == expected


def test_a_stage_trained_before_its_training_section_gained_a_field_was_trained_with_its_added_value(tmp_path):
    older = load_config("smoke").to_dict()
    del older["train_critic"]["precision"]  # critics trained before training had a precision
    assert ADDED_FIELDS["train_critic.precision"] == "float32"
    for precision, expected in (("float32", "current"), ("bfloat16", "stale: config train_critic changed")):
        config = load_config("smoke", train_critic__precision=precision)
        store = CheckpointStore(config, tmp_path / precision, shipped=tmp_path / "shipped")
        for stage in ("vision", "pretrain"):
            _finished(store, stage, config)
        out = store.trained_dir("critic")
        out.mkdir(parents=True)
        (out / "done.json").write_text(json.dumps({"fingerprint": "critic", "config": older}))
        assert stage_status(store)["critic"] == expected


def test_an_episode_record_made_before_a_field_was_added_was_made_with_its_added_value():
    now = {"config": {"validity": {"threshold": 0.8, "insert_threshold": 0.0}}}
    older = {"config": {"validity": {"threshold": 0.8}}}  # gated runs made before the perception head could decide
    assert ADDED_FIELDS["validity.insert_threshold"] == 0.0 and record_changes(as_now(older), now) == []
    assert older == {"config": {"validity": {"threshold": 0.8}}}  # the kept record itself is left as it was
    reading = {"config": {"validity": {"threshold": 0.8, "insert_threshold": 0.8}}}
    assert record_changes(as_now(older), reading) == ["config.validity.insert_threshold: 0.0 -> 0.8"]
    assert record_changes(as_now({"config": {}}), {"config": {"env": {"max_steps": 5}}}) == [
        "config.env.max_steps: None -> 5"]  # a field not in ADDED_FIELDS is unknown


def test_an_episode_file_is_current_only_with_the_record_it_would_run_with(tmp_path):
    config = load_config("smoke")
    store = CheckpointStore(config, tmp_path / "results", shipped=tmp_path / "shipped")
    episodes = tmp_path / "results" / "smoke" / "episodes"
    episodes.mkdir(parents=True)
    out = episodes / "random_none.csv"
    out.write_text("method\n")
    record = agent_record("random", "none", store)
    record_path(out).write_text(json.dumps({"random/none": {"record": record}}))
    assert episode_status(store, episodes) == {"random_none.csv": "current"}
    longer = CheckpointStore(load_config("smoke", env__max_steps=7), tmp_path / "results", shipped=tmp_path / "shipped")
    assert episode_status(longer, episodes) == {"random_none.csv": "stale: config changed"}
    (episodes / "bc_none.csv").write_text("method\n")  # no record, no model
    assert episode_status(store, episodes)["bc_none.csv"].startswith("stale: no usable run record")
    text, current = report(store, episodes)
    assert not current and "random_none.csv" in text and "missing" in text
    models, files = (block.splitlines()[1:] for block in text.split("episodes in"))

    def value_columns(lines: list[str]) -> set[int]:  # where each line's status starts, after its name
        return {len(line) - len(line[2:].split(" ", 1)[1].lstrip()) for line in lines}

    # each block's statuses in one column, one space after its longest name
    assert value_columns(models) == {2 + max(map(len, stage_status(store))) + 1}
    assert value_columns(files) == {2 + len("random_none.csv") + 1}


def test_fields_a_method_no_longer_reads_do_not_make_its_episodes_stale(tmp_path):
    store = CheckpointStore(load_config("smoke"), tmp_path / "results", shipped=tmp_path / "shipped")
    episodes = tmp_path / "results" / "smoke" / "episodes"
    episodes.mkdir(parents=True)
    out = episodes / "random_none.csv"
    out.write_text("method\n")
    record = agent_record("random", "none", store)
    # an older record that also kept the planner, which the random floor does not read
    older = {**record, "config": {**record["config"], "planner": {"num_paths": 3}}}
    record_path(out).write_text(json.dumps({"random/none": {"record": older}}))
    assert episode_status(store, episodes) == {"random_none.csv": "current"}
    # a field the method reads now, which the older record lacks, is unknown: stale
    lacking = {**record, "config": {k: v for k, v in record["config"].items() if k != "env"}}
    record_path(out).write_text(json.dumps({"random/none": {"record": lacking}}))
    assert episode_status(store, episodes) == {"random_none.csv": "stale: config changed"}


def test_bc_records_the_episode_memory_it_reads_and_nothing_else_of_the_planner(tmp_path, monkeypatch):
    monkeypatch.setattr(CheckpointStore, "fingerprint", lambda self, stage: stage)  # no trained model needed
    monkeypatch.setattr(CheckpointStore, "weights_digest", lambda self, stage: stage)
    records = {avoid: agent_record("bc", "none", CheckpointStore(
        load_config("smoke", planner__avoid_refused=avoid, planner__sigma=2.0), tmp_path, shipped=tmp_path))
        for avoid in (True, False)}
    assert records[True]["config"]["planner"] == {"avoid_refused": True}
    assert records[False]["config"]["planner"] == {"avoid_refused": False}


def test_a_corrupt_run_record_is_named_in_the_status(tmp_path):
    store = CheckpointStore(load_config("smoke"), tmp_path / "results", shipped=tmp_path / "shipped")
    episodes = tmp_path / "results" / "smoke" / "episodes"
    episodes.mkdir(parents=True)
    (episodes / "random_none.csv").write_text("method\n")
    record_path(episodes / "random_none.csv").write_text("{oops")
    status = episode_status(store, episodes)["random_none.csv"]
    assert status.startswith("stale: no usable run record") and f"{episodes / 'random_none.run.json'}" in status


def test_the_hand_rule_is_no_part_of_a_run_without_the_trigger_or_without_the_memory(tmp_path, monkeypatch):
    monkeypatch.setattr(CheckpointStore, "fingerprint", lambda self, stage: stage)
    monkeypatch.setattr(CheckpointStore, "weights_digest", lambda self, stage: stage)
    store = CheckpointStore(load_config("smoke"), tmp_path, shipped=tmp_path)
    always = agent_record("ours_always_reflect", "sim", store)["config"]["planner"]
    ours = agent_record("ours", "sim", store)["config"]["planner"]
    assert "never_confident_when_refused_or_tried" not in always and not always["use_trigger"]
    assert "never_confident_when_refused_or_tried" in ours
    forgetful = CheckpointStore(load_config("smoke", planner__avoid_refused=False, planner__replay_observed=False),
                                tmp_path, shipped=tmp_path)
    assert "never_confident_when_refused_or_tried" not in agent_record("ours", "sim", forgetful)["config"]["planner"]
