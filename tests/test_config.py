import dataclasses
import re

import pytest

from vgmr.config import PRESETS, Config, config_from_dict, load_config, parse_override
from vgmr.config_checks import BOUNDS, FREE, TRAIN_SECTIONS, field_types, leaves


@pytest.mark.parametrize("scale", list(PRESETS))
def test_every_preset_resolves_and_round_trips(scale):
    config = load_config(scale)
    assert config.scale == scale
    assert config_from_dict(config.to_dict()) == config


def test_overrides_by_keyword_and_by_dotted_key():
    assert load_config("smoke", env__failure_rate=0.25).env.failure_rate == 0.25
    assert load_config("smoke", **{"env.max_steps": 7}).env.max_steps == 7


def test_command_line_overrides_stay_text_for_their_field_to_type_and_name_a_malformed_one():
    assert parse_override("vlm__patch_size=12") == ("vlm__patch_size", "12")
    assert load_config("smoke", **dict([parse_override("vlm__patch_size=16")])).vlm.patch_size == 16
    assert load_config("smoke", **dict([parse_override("zero_shot__model=1e3")])).zero_shot.model == "1e3"
    with pytest.raises(ValueError, match="--set 'vlm__patch_size'; allowed: section__field=value"):
        parse_override("vlm__patch_size")


def test_unknown_scale_section_or_field_lists_the_allowed_ones():
    with pytest.raises(ValueError, match="allowed: smoke, default, paper"):
        load_config("huge")
    with pytest.raises(ValueError, match="unknown config section 'envv'"):
        load_config("smoke", envv__image_size=3)
    with pytest.raises(ValueError, match="unknown config field 'size'.*allowed: level, image_size"):
        load_config("smoke", env__size=3)


def test_invalid_values_name_the_value_and_the_range():
    with pytest.raises(ValueError, match="env.image_size=1000; allowed: 16 to 128"):
        load_config("default", env__image_size=1000)
    with pytest.raises(ValueError, match="train_policy.schedule='linear'; allowed: constant, cosine"):
        load_config("default", train_policy__schedule="linear")
    with pytest.raises(ValueError, match="warmup_steps=-1"):
        load_config("default", train_critic__warmup_steps=-1)
    with pytest.raises(ValueError, match="data.describe_rate=2.0; allowed: 0 <= describe_rate <= 1"):
        load_config("default", data__describe_rate=2)
    with pytest.raises(ValueError, match="data.replay_rate=0.0; allowed: 0 < replay_rate <= 1"):
        load_config("default", data__replay_rate=0)
    with pytest.raises(ValueError, match="planner.horizon is derived from data.horizon; allowed: set data.horizon"):
        load_config("default", planner__horizon=5)
    assert load_config("default", data__horizon=5).planner.horizon == 5
    with pytest.raises(ValueError, match="data.demo_noise_rate=1.0; allowed"):
        load_config("default", data__demo_noise_rate=1.0)
    with pytest.raises(ValueError, match="data.demo_retry_rate=1.0; allowed"):
        load_config("default", data__demo_retry_rate=1.0)
    with pytest.raises(ValueError, match="data.describe_source='goal'; allowed: demos, perception"):
        load_config("default", data__describe_source="goal")
    with pytest.raises(ValueError, match="describe_source='perception' needs the vision stage"):
        load_config("default", data__describe_source="perception", train_vision__max_epochs=0)


@pytest.mark.parametrize("text, value", [("true", True), ("True", True), ("1", True), ("yes", True),
                                         ("false", False), ("False", False), ("0", False), ("no", False)])
def test_booleans_take_their_usual_spellings(text, value):
    assert load_config("smoke", planner__use_trigger=text).planner.use_trigger is value


def test_numbers_and_lists_are_typed_by_their_field():
    config = load_config("smoke", env__max_steps="7", env__failure_rate="0.25", critic__depths="[1, 1, 1, 1]",
                         dynamics__block_out_channels="8,16,16")
    assert (config.env.max_steps, config.env.failure_rate) == (7, 0.25)
    assert config.critic.depths == [1, 1, 1, 1] and config.dynamics.block_out_channels == [8, 16, 16]
    assert type(load_config("smoke", data__replay_rate=1).data.replay_rate) is float
    for bad in ("1.5", 1.5, "abc", True):
        with pytest.raises(ValueError, match=r"env.max_steps=.*; allowed: an integer"):
            load_config("smoke", env__max_steps=bad)
    with pytest.raises(ValueError, match=r"planner.num_paths='abc'; allowed: an integer"):
        load_config("smoke", **dict([parse_override("planner__num_paths=abc")]))
    with pytest.raises(ValueError, match=r"planner.sigma='nan'; allowed: a finite number"):
        load_config("smoke", planner__sigma="nan")


def every_field():
    """(key, type) of every field of every section of `Config`, found by introspection."""
    config = Config()
    return [(f"{section}.{name}" if section else name, field_types(type(holder))[name])
            for section, holder, name in leaves(config)]


WRONGLY_TYPED = {bool: "maybe", int: "1.5", float: "abc", str: 5, list[int]: "a,b"}


@pytest.mark.parametrize("key, kind", every_field(), ids=[key for key, _ in every_field()])
def test_every_field_rejects_a_value_of_the_wrong_type_naming_the_field(key, kind):
    bad = WRONGLY_TYPED[kind]
    with pytest.raises(ValueError, match=rf"^{re.escape(key)}={re.escape(repr(bad))}; allowed: "):
        config_from_dict({**Config().to_dict(), **_nested(key, bad)})


def _nested(key, value):
    section, _, name = key.rpartition(".")
    return {section: {**Config().to_dict()[section], name: value}} if section else {name: value}


# An out-of-range value for every field that has a range: a new field without a bound fails
# `test_every_field_has_a_bound_or_is_free`, one without a case here the test below.
TRAIN_OUT_OF_RANGE = {"batch_size": 0, "lr": 0.0, "weight_decay": -0.1, "schedule": "linear", "warmup_steps": -1,
                      "max_epochs": 0, "patience": 0, "val_fraction": 1.0, "max_minutes": -1.0,
                      "checkpoint_every": -1, "precision": "float16"}
OUT_OF_RANGE = {
    "scale": "huge", "seed": -1,
    "env.level": "easy", "env.image_size": 8, "env.failure_rate": 1.0, "env.max_steps": 0,
    "vlm.image_size": 0, "vlm.patch_size": 0, "vlm.vision_layers": 0, "vlm.vision_width": 0, "vlm.vision_heads": 0,
    "vlm.text_layers": 0, "vlm.text_width": 0, "vlm.text_heads": 0, "vlm.history_len": -1, "vlm.num_candidates": 0,
    "vlm.prompt_format": "USER:", "vlm.dtype": "int8",
    "critic.image_size": 0, "critic.depths": [], "critic.hidden_sizes": [16, 0, 64, 128], "critic.embedding_size": 0,
    "critic.plan_embedding_size": -1,
    "trigger.in_features": 0, "trigger.hidden_size": 0, "trigger.positive_weight": 0.0, "trigger.threshold": 1.0,
    "trigger.inputs": "logits", "trigger.label": "success", "trigger.early_stop": "auroc",
    "dynamics.image_size": 0, "dynamics.block_out_channels": [], "dynamics.layers_per_block": 0,
    "dynamics.num_train_timesteps": 0, "dynamics.num_inference_steps": 0, "dynamics.prediction_type": "noise",
    "dynamics.cond_dropout": 1.0, "dynamics.guidance_scale": 0.5, "dynamics.image_guidance_scale": 0.5,
    "dynamics.dtype": "int8", "dynamics.changed_weight": 0.5,
    "validity.image_size": 0, "validity.depths": [], "validity.hidden_sizes": [8, 0], "validity.embedding_size": 0,
    "validity.threshold": 0.0,
    "validity.insert_threshold": 1.0,
    **{f"data.{name}": 0 for name in ("n_train_tasks", "n_configs", "n_perception_tasks", "n_rollout_tasks",
                                      "n_rollout_configs", "horizon", "shard_size", "n_validity_tasks",
                                      "n_validity_configs", "n_trigger_tasks")},
    "data.n_gate_boards": -1,
    **{f"data.{name}": 1.5 for name in ("branch_rate", "p_learner", "describe_rate", "plan_noise_rate")},
    **{f"data.{name}": 1.0 for name in ("demo_failure_rate", "demo_noise_rate", "demo_retry_rate",
                                        "branch_failure_rate", "validity_noise_rate")},
    "data.history_len": -1, "data.describe_source": "goal", "data.replay_rate": 0.0,
    **{f"planner.{name}": 0 for name in ("num_paths", "beam_width", "horizon", "n_base", "mcts_simulations")},
    **{f"planner.{name}": -0.5 for name in ("alpha1", "alpha2", "gamma", "tie_margin", "mcts_exploration")},
    "planner.plausibility": 1.0, "planner.aggregation": "vote", "planner.value": "guess",
    "zero_shot.base_url": "localhost:8000", "zero_shot.api_key_env": "MY KEY", "zero_shot.timeout_s": 0.0,
    **{f"{section}.{name}": value for section in TRAIN_SECTIONS for name, value in TRAIN_OUT_OF_RANGE.items()},
    "train_vision.max_epochs": -1,
}


def test_every_field_has_a_bound_or_is_free():
    assert {key for key, _ in every_field()} == set(BOUNDS) | FREE
    assert set(OUT_OF_RANGE) == set(BOUNDS)


@pytest.mark.parametrize("key", sorted(OUT_OF_RANGE))
def test_every_bound_rejects_a_value_out_of_range_naming_the_field(key):
    bad = OUT_OF_RANGE[key]
    with pytest.raises(ValueError, match=rf"^{re.escape(key)}={re.escape(repr(bad))}; allowed: "):
        config_from_dict({**Config().to_dict(), **_nested(key, bad)})


def test_the_vision_stage_may_be_skipped_and_the_others_may_not():
    skipped = load_config("default", train_vision__max_epochs=0, data__describe_source="demos")
    assert skipped.train_vision.max_epochs == 0
    with pytest.raises(ValueError, match=r"train_policy.max_epochs=0; allowed: >= 1"):
        load_config("default", train_policy__max_epochs=0)
    with pytest.raises(ValueError, match=r"train_vision.batch_size=0; allowed: >= 1"):
        load_config("default", train_vision__batch_size=0, train_vision__lr=-1)
    with pytest.raises(ValueError, match=r"validity.insert_threshold=0.6; allowed: 0 without the vision stage"):
        load_config("default", train_vision__max_epochs=0, data__describe_source="demos",
                    validity__insert_threshold=0.6)


def test_the_hand_rule_is_inert_without_the_trigger_or_without_the_memory():
    planner = load_config("default").planner
    assert planner.inert_fields() == ()
    for change in ({"use_trigger": False}, {"avoid_refused": False, "replay_observed": False}):
        assert dataclasses.replace(planner, **change).inert_fields() == ("never_confident_when_refused_or_tried",)
    assert dataclasses.replace(planner, avoid_refused=False).inert_fields() == ()  # the replay alone is a memory


def test_a_training_field_added_since_leaves_the_fingerprint_alone_at_the_value_it_was_added_with():
    from vgmr.config import train_section_fields

    assert "precision" not in train_section_fields(load_config("smoke"), "train_critic")  # as before the field existed
    bfloat16 = load_config("smoke", train_critic__precision="bfloat16")
    assert train_section_fields(bfloat16, "train_critic")["precision"] == "bfloat16"
    assert train_section_fields(load_config("smoke"), "train_critic")["lr"] == load_config("smoke").train_critic.lr
