import dataclasses

import numpy as np
import pytest
import torch

from vgmr.evaluation.validation import psnr
from vgmr.models import ACTIONS, DiffusionDynamics, Dynamics, InstructPix2PixDynamics, SimDynamics
from vgmr.models.dynamics import SimGatedDynamics


def generator(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.fixture(scope="module")
def dynamics():
    from vgmr.config import load_config

    # epsilon: a new model of the default "change" objective copies the current image whatever the noise
    return DiffusionDynamics(dataclasses.replace(load_config("smoke").dynamics, prediction_type="epsilon"), seed=0)


def test_unet_layout(dynamics, cfg):
    unet = dynamics.unet
    assert unet.config.in_channels == 6 and unet.config.out_channels == 3  # noisy next + current image
    assert unet.config.sample_size == cfg.dynamics.image_size
    assert unet.config.num_class_embeds == len(ACTIONS) + 1  # every action + the null action
    assert all("CrossAttn" not in block for block in unet.config.down_block_types)
    assert type(dynamics.scheduler).__name__ == "DDIMScheduler"
    assert isinstance(dynamics, Dynamics)


def test_imagine_shapes_and_seeding(dynamics, cfg, images):
    size = cfg.dynamics.image_size
    current = images(3, size)
    actions = ["pick up red", "insert blue", "done"]
    out = dynamics.imagine(current, actions, generator=generator(0))
    assert out.shape == current.shape and out.dtype == np.uint8
    assert np.array_equal(out, dynamics.imagine(current, actions, generator=generator(0)))
    assert not np.array_equal(out, dynamics.imagine(current, actions, generator=generator(1)))
    with pytest.raises(ValueError, match="not an action"):
        dynamics.imagine(current, ["fly red", "done", "done"])


def test_guidance_off_is_one_pass(cfg, images):
    plain = DiffusionDynamics(dataclasses.replace(cfg.dynamics, guidance_scale=1.0))
    out = plain.imagine(images(2, cfg.dynamics.image_size), ["done", "insert red"], generator=generator())
    assert out.shape == (2, cfg.dynamics.image_size, cfg.dynamics.image_size, 3)


@pytest.mark.parametrize("prediction_type", ["v_prediction", "sample"])
def test_other_objectives_train(cfg, images, prediction_type):
    model = DiffusionDynamics(dataclasses.replace(cfg.dynamics, prediction_type=prediction_type))
    size = cfg.dynamics.image_size
    loss = model.loss(images(2, size), ["done", "insert red"], images(2, size), generator=generator())
    loss.backward()
    assert torch.isfinite(loss)


def test_samples_in_its_dtype_close_to_float32(cfg, images):
    trained = dataclasses.replace(cfg.dynamics, dtype="float32", prediction_type="epsilon")  # not a copy
    full = DiffusionDynamics(trained, seed=0)
    half = DiffusionDynamics(dataclasses.replace(trained, dtype="bfloat16", num_inference_steps=3), seed=0)
    assert half.unet.dtype == torch.bfloat16 and half.config.num_inference_steps == 3
    current, actions = images(3, cfg.dynamics.image_size), ["pick up red", "insert blue", "done"]
    full.config = dataclasses.replace(full.config, num_inference_steps=3)
    ours, reference = (m.imagine(current, actions, generator=generator(0)) for m in (half, full))
    assert (psnr(ours, reference) > 20).all()  # rounding, not a different image (26 dB measured)
    assert not np.array_equal(ours, reference)


def test_a_new_change_model_imagines_the_current_image_and_an_epsilon_one_noise(cfg, images):
    current, actions = images(2, cfg.dynamics.image_size), ["pick up red", "insert blue"]
    change, epsilon = (DiffusionDynamics(dataclasses.replace(cfg.dynamics, prediction_type=kind), seed=0)
                       for kind in ("change", "epsilon"))
    assert np.array_equal(change.imagine(current, actions, generator=generator(0)), current)
    assert (psnr(epsilon.imagine(current, actions, generator=generator(0)), current) < 15).all()


@pytest.mark.parametrize("prediction_type, reduction", [("epsilon", 10), ("change", 3)])  # change: 4.4x measured
def test_overfits_one_batch(cfg, images, prediction_type, reduction):
    # float32 weights, as the pipeline trains
    model = DiffusionDynamics(dataclasses.replace(cfg.dynamics, dtype="float32", prediction_type=prediction_type),
                              seed=0)
    size = cfg.dynamics.image_size
    current, following = images(4, size), images(4, size)
    actions = ["pick up red", "insert blue", "done", "reorient green"]
    optimizer = torch.optim.AdamW(model.parameters(), lr=3e-3)
    model.unet.train()
    losses = []
    for _ in range(70):
        # the same noise, timesteps and dropout each step: one fixed batch to overfit
        loss = model.loss(current, actions, following, generator=generator(0))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] / reduction


def test_the_pixels_an_action_changes_weigh_changed_weight_in_the_loss(cfg, images):
    size = cfg.dynamics.image_size
    current = images(2, size)
    moved = current.copy()
    moved[:, : size // 4] = 255 - moved[:, : size // 4]  # a quarter of each frame changes
    plain = DiffusionDynamics(cfg.dynamics, seed=0)
    heavy = DiffusionDynamics(dataclasses.replace(cfg.dynamics, changed_weight=5.0), seed=0)
    actions = ["pick up red", "done"]
    with torch.no_grad():
        assert torch.equal(plain.loss(current, actions, current, generator(1)),
                           heavy.loss(current, actions, current, generator(1)))  # nothing changed: weights all 1
        assert not torch.allclose(plain.loss(current, actions, moved, generator(1)),
                                  heavy.loss(current, actions, moved, generator(1)))


def test_save_load_round_trip(dynamics, cfg, images, tmp_path):
    dynamics.save_pretrained(tmp_path / "dyn")
    loaded = DiffusionDynamics.from_pretrained(tmp_path / "dyn")
    assert loaded.config == dynamics.config
    current = images(2, cfg.dynamics.image_size)
    actions = ["pick up red", "put down red"]
    assert np.array_equal(loaded.imagine(current, actions, generator=generator(3)),
                          dynamics.imagine(current, actions, generator=generator(3)))


def test_missing_and_corrupt_checkpoints_name_the_path(dynamics, tmp_path, corrupt):
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "gone")):
        DiffusionDynamics.from_pretrained(tmp_path / "gone")
    dynamics.save_pretrained(tmp_path / "dyn")
    corrupt(tmp_path / "dyn" / "unet" / "diffusion_pytorch_model.safetensors")
    with pytest.raises(ValueError, match=str(tmp_path / "dyn")):
        DiffusionDynamics.from_pretrained(tmp_path / "dyn")


def test_sim_dynamics_matches_env_steps():
    from vgmr.env import AssemblyEnv, Expert, generate_task

    env = AssemblyEnv(generate_task(0), image_size=32)
    try:
        obs, _ = env.reset(seed=0)
        sim = SimDynamics(env)
        state = env.get_state()
        action = Expert(env.task).act(state)
        imagined = sim.imagine(obs["image"][None], [action], states=[state])
        assert env.get_state() == state  # imagining leaves the env alone
        stepped, *_ = env.step(action)
        assert np.array_equal(imagined[0], stepped["image"])
        # invalid and malformed actions change nothing, as in the env
        unchanged = sim.transition([state, state], ["insert " + env.task.colors[0] + "x", "done"])
        assert unchanged == [state, state]
        with pytest.raises(ValueError, match="states"):
            sim.imagine(obs["image"][None], [action])
    finally:
        env.close()


def test_behind_a_perfect_gate_a_refused_action_changes_nothing_and_an_accepted_one_is_drawn(dynamics):
    from vgmr.env import AssemblyEnv, Expert, generate_task

    env = AssemblyEnv(generate_task(0), image_size=dynamics.config.image_size)
    try:
        obs, _ = env.reset(seed=0)
        gated, state = SimGatedDynamics(dynamics, env), env.get_state()
        actions = [Expert(env.task).act(state), "insert " + env.task.colors[0] + "x"]  # accepted, refused
        images = np.stack([obs["image"]] * 2)
        imagined = gated.imagine(images, actions, states=[state] * 2, generator=generator())
        drawn = dynamics.imagine(images[:1], actions[:1], generator=generator())
        assert np.array_equal(imagined[0], drawn[0]) and not np.array_equal(imagined[0], images[0])
        assert np.array_equal(imagined[1], images[1])
        with pytest.raises(ValueError, match="states"):
            gated.imagine(images, actions)
    finally:
        env.close()


def _save_tiny_instruct_pix2pix(path) -> None:
    """A pipeline in InstructPix2Pix's layout, a few thousand parameters per component."""
    from diffusers import AutoencoderKL, DDIMScheduler, StableDiffusionInstructPix2PixPipeline, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel

    from vgmr.models.tokenizer import build_tokenizer

    torch.manual_seed(0)
    tokenizer = build_tokenizer()
    tokenizer.model_max_length = 8
    text_encoder = CLIPTextModel(CLIPTextConfig(
        vocab_size=len(tokenizer), hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
        max_position_embeddings=8, pad_token_id=tokenizer.pad_token_id, eos_token_id=tokenizer.eos_token_id,
    ))
    unet = UNet2DConditionModel(
        sample_size=8, in_channels=8, out_channels=4, layers_per_block=1, block_out_channels=(8, 16),
        down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"), up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"),
        cross_attention_dim=16, norm_num_groups=8, attention_head_dim=4,
    )
    vae = AutoencoderKL(
        down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2,
        block_out_channels=(8, 8), latent_channels=4, norm_num_groups=8, sample_size=32,
    )
    StableDiffusionInstructPix2PixPipeline(
        vae=vae, text_encoder=text_encoder, tokenizer=tokenizer, unet=unet, scheduler=DDIMScheduler(),
        safety_checker=None, feature_extractor=None, requires_safety_checker=False,
    ).save_pretrained(path)


def test_instruct_pix2pix_from_a_local_directory(cfg, images, tmp_path):
    _save_tiny_instruct_pix2pix(tmp_path / "ip2p")
    config = dataclasses.replace(cfg.dynamics, pretrained_dir=str(tmp_path / "ip2p"), num_inference_steps=2)
    model = InstructPix2PixDynamics(config)
    current = images(2, 32)
    out = model.imagine(current, ["pick up red", "insert blue"], generator=generator(0))
    assert out.shape == current.shape and out.dtype == np.uint8
    assert np.array_equal(out, model.imagine(current, ["pick up red", "insert blue"], generator=generator(0)))
    assert isinstance(model, Dynamics)
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "none")):
        InstructPix2PixDynamics.from_pretrained(tmp_path / "none")


def test_loads_straight_into_the_runs_sampling_dtype_keeping_float32_weights(dynamics, cfg, tmp_path, caplog):
    from vgmr.models.common import save_config

    dynamics.save_pretrained(tmp_path / "dyn")  # float32 weights, as training writes them
    save_config(dataclasses.replace(dynamics.config, dtype="bfloat16"), tmp_path / "dyn")  # and samples in bf16
    half = DiffusionDynamics.from_pretrained(tmp_path / "dyn")
    assert half.unet.dtype == torch.bfloat16
    full = DiffusionDynamics.from_pretrained(tmp_path / "dyn", run=dataclasses.replace(cfg.dynamics, dtype="float32"))
    assert full.unet.dtype == torch.float32 and full.config.dtype == "float32"
    for saved, loaded in zip(dynamics.unet.parameters(), full.unet.parameters()):
        assert torch.equal(saved, loaded)  # not rounded through bfloat16 on the way
    assert "Casting directly" not in caplog.text
