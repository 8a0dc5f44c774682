import pytest

from vgmr.config import PRESETS, config_from_dict, load_config, parse_override


@pytest.mark.parametrize("scale", list(PRESETS))
def test_every_preset_resolves_and_round_trips(scale):
    config = load_config(scale)
    assert config.scale == scale
    assert config_from_dict(config.to_dict()) == config


def test_overrides_by_keyword_and_by_dotted_key():
    assert load_config("smoke", env__failure_rate=0.25).env.failure_rate == 0.25
    assert load_config("smoke", **{"env.max_steps": 7}).env.max_steps == 7


def test_command_line_overrides_read_json_values_and_name_a_malformed_one():
    assert parse_override("vlm__patch_size=12") == ("vlm__patch_size", 12)
    assert parse_override("zero_shot__model=gpt") == ("zero_shot__model", "gpt")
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
    with pytest.raises(ValueError, match="data.describe_rate=2; allowed"):
        load_config("default", data__describe_rate=2)
    with pytest.raises(ValueError, match="data.replay_rate=0; allowed: 0 < replay_rate <= 1"):
        load_config("default", data__replay_rate=0)
    with pytest.raises(ValueError, match="planner.horizon=5 but data.horizon=3"):
        load_config("default", planner__horizon=5)
    assert load_config("default", planner__horizon=5, data__horizon=5).planner.horizon == 5
    with pytest.raises(ValueError, match="data.demo_noise_rate=1.0; allowed"):
        load_config("default", data__demo_noise_rate=1.0)
    with pytest.raises(ValueError, match="data.demo_retry_rate=1.0; allowed"):
        load_config("default", data__demo_retry_rate=1.0)
    with pytest.raises(ValueError, match="data.describe_source='goal'; allowed: 'demos' or 'perception'"):
        load_config("default", data__describe_source="goal")
    with pytest.raises(ValueError, match="describe_source='perception' needs the vision stage"):
        load_config("default", data__describe_source="perception", train_vision__max_epochs=0)
