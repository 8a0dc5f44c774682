import pytest

from vgmr.config import load_config


@pytest.mark.parametrize("scale", ["smoke", "default", "paper"])
def test_presets_fit_together(scale):
    config = load_config(scale)
    if not config.vlm.pretrained_dir:
        assert config.trigger.in_features == config.vlm.text_width
        assert config.vlm.image_size == config.critic.image_size == config.dynamics.image_size == config.env.image_size
    assert config.critic.depths == [3, 4, 6, 3] and config.trigger.hidden_size == 64


def test_paper_scale_loads_local_checkpoints():
    config = load_config("paper")
    assert config.vlm.pretrained_dir and config.dynamics.pretrained_dir
    assert config.critic.hidden_sizes == [64, 128, 256, 512]


@pytest.mark.parametrize("override, message", [
    ({"vlm__image_size": 64}, "vlm.image_size is derived from env.image_size"),
    ({"critic__image_size": 64}, "critic.image_size is derived from env.image_size"),
    ({"vlm__patch_size": 7}, "patch_size"),
    ({"trigger__in_features": 10}, "vlm.text_width"),
    ({"trigger__positive_weight": 0.0}, "positive_weight"),
    ({"dynamics__prediction_type": "noise"}, "prediction_type"),
    ({"dynamics__guidance_scale": 0.5}, "guidance_scale"),
    ({"critic__hidden_sizes": [8, 8]}, "one width per stage"),
    ({"vlm__prompt_format": "USER:"}, "prompt"),
])
def test_bad_model_fields_are_named(override, message):
    with pytest.raises(ValueError, match=message):
        load_config("default", **override)
