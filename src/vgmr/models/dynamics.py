"""Dynamics models: imagine the image after an action, `imagine(images, actions) -> images`.

- `SimDynamics`: exact, from env state snapshots (the "sim" variants of the paper's figures);
- `SimGatedDynamics`: a learned model's images, the simulator's verdict on which actions change anything;
- `DiffusionDynamics`: a pixel-space `diffusers.UNet2DConditionModel` trained from scratch;
- `InstructPix2PixDynamics` (`dynamics_ip2p.py`): the paper's InstructPix2Pix, loaded locally.

Images are uint8 arrays (B, H, W, 3); one action (text) per image; one step per call, so an
H-step future is H calls. Learned models ignore `states`; the simulator needs them. The goal
images go along for a model that reads them (`vgmr.models.validity.RefusalGate`); the others ignore them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler, UNet2DConditionModel

from vgmr.config import DynamicsConfig, with_inference_fields
from vgmr.env.actions import COLORS, all_actions, parse_action
from vgmr.models.common import (
    CONFIG_FILE,
    load_config_section,
    require_dir,
    resolve_device,
    resolve_dtype,
    save_config,
    seeded,
    to_float_images,
    to_uint8_images,
)

# Every action over the full palette gets a learned embedding; one more id is the null
# action that classifier-free guidance contrasts with.
ACTIONS: tuple[str, ...] = tuple(all_actions(COLORS))
NULL_ACTION = len(ACTIONS)
CHANGED_LEVEL = 25
"""a pixel counts as changed when a channel moves by more than this (of 255)"""


@runtime_checkable
class Dynamics(Protocol):
    """Predicts the next image of each (image, action) pair."""

    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None, goal_images: np.ndarray | None = None) -> np.ndarray:
        """uint8 (B, H, W, 3) images and B actions -> uint8 (B, H, W, 3) next images."""
        ...


class SimDynamics:
    """Exact dynamics from the env's rules and renderer (failure rate 0, the env untouched).

    The simulator needs the symbolic states behind the images: `imagine(images, actions,
    states)`, or `transition` + `render` to follow the states through an H-step plan.
    An invalid action leaves the state (and the image) unchanged, as in the env.
    """

    def __init__(self, env: Any = None, image_size: int = 96):
        self.env = env
        self.image_size = env.image_size if env is not None else image_size

    def bind(self, task: Any) -> None:
        """Simulate `task` from now on (an evaluation moves from task to task)."""
        if self.env is not None and self.env.task == task:
            return
        from vgmr.env import AssemblyEnv  # MuJoCo loads only when simulating

        if self.env is not None:
            self.env.close()
        self.env = AssemblyEnv(task, image_size=self.image_size)

    def transition(self, states: Sequence[Any], actions: Sequence[str]) -> list[Any]:
        """The state after each action, as `env.step` would give with ε = 0."""
        from vgmr.env.rules import transition  # the env imports MuJoCo: load it only when simulating

        task = self.env.task
        next_states = []
        for state, action in zip(states, actions, strict=True):
            try:
                next_state, _ = transition(task, state, parse_action(action, task.colors))
            except ValueError:  # a malformed action, like an invalid one, changes nothing
                next_state = state
            next_states.append(next_state)
        return next_states

    def render(self, states: Sequence[Any]) -> np.ndarray:
        """uint8 (B, H, W, 3) images of `states`."""
        return np.stack([self.env.render_state(state) for state in states])

    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None, goal_images: np.ndarray | None = None) -> np.ndarray:
        if states is None:
            raise ValueError("SimDynamics.imagine needs the states behind the images (states=...)")
        return self.render(self.transition(states, actions))


class SimGatedDynamics(SimDynamics):
    """A learned model's futures behind a perfect gate: the simulator's rules decide which actions the
    env refuses (those change nothing), and `drawing` imagines the others. The upper bound of what any
    learned gate (`vgmr.models.validity.RefusalGate`) can give the planner; it needs the true states."""

    def __init__(self, drawing: Dynamics, env: Any = None, image_size: int = 96):
        super().__init__(env, image_size)
        self.drawing = drawing

    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None, goal_images: np.ndarray | None = None) -> np.ndarray:
        if states is None:
            raise ValueError("SimGatedDynamics.imagine needs the states behind the images (states=...)")
        accepted = np.array([after != before for after, before in zip(self.transition(states, actions), states)])
        return imagine_accepted(self.drawing, accepted, images, actions, states, generator, goal_images)


def imagine_accepted(drawing: Dynamics, accepted: np.ndarray, images: np.ndarray, actions: Sequence[str],
                     states: Sequence[Any] | None = None, generator: torch.Generator | None = None,
                     goal_images: np.ndarray | None = None) -> np.ndarray:
    """`drawing`'s futures of the actions `accepted` (bool (B,)) lets through, and the image as it was
    for the others: the env leaves the image unchanged after a refused action. What a refusal gate
    imagines, whoever decides the refusals."""
    out = images.copy()  # (B, H, W, 3)
    if accepted.any():
        keep = np.flatnonzero(accepted)
        out[keep] = drawing.imagine(images[keep], [actions[i] for i in keep],
                                    None if states is None else [states[i] for i in keep], generator=generator,
                                    goal_images=None if goal_images is None else goal_images[keep])
    return out


def action_ids(actions: Sequence[str], device: torch.device) -> torch.Tensor:
    """Action texts -> embedding ids (B,), normalised by the action parser."""
    return torch.tensor([ACTIONS.index(str(parse_action(action))) for action in actions], device=device)


def _build_unet(config: DynamicsConfig) -> UNet2DConditionModel:
    """Pixel-space UNet: noisy next image + current image in (6 channels), its prediction out (3).

    The action enters through the class embedding, added to the time embedding; no
    cross-attention blocks, which cost 3x more on CPU for a one-token condition.
    """
    levels = len(config.block_out_channels)
    return UNet2DConditionModel(
        sample_size=config.image_size, in_channels=6, out_channels=3,
        down_block_types=("DownBlock2D",) * levels, up_block_types=("UpBlock2D",) * levels,
        mid_block_type="UNetMidBlock2D", block_out_channels=tuple(config.block_out_channels),
        layers_per_block=config.layers_per_block, num_class_embeds=NULL_ACTION + 1,
        norm_num_groups=min(8, config.block_out_channels[0]),
        attention_head_dim=config.block_out_channels[-1] // 2,
    )


class DiffusionDynamics:
    """Action-conditioned image-to-image diffusion (`.unet`, DDIM `.scheduler`), trained from scratch."""

    def __init__(self, config: DynamicsConfig, seed: int = 0, device: str | torch.device | None = None,
                 unet: UNet2DConditionModel | None = None, scheduler: DDIMScheduler | None = None):
        """A new model from `config` (seeded), or the given trained `unet` and `scheduler`."""
        self.config = config
        self.device = resolve_device(device)
        if unet is None:
            with seeded(seed):
                unet = _build_unet(config)
            if config.prediction_type == "change":  # a new model imagines no change: it copies the current image
                torch.nn.init.zeros_(unet.conv_out.weight)
                torch.nn.init.zeros_(unet.conv_out.bias)
        self.unet = unet
        # "change": the UNet predicts next - current, which `predict` turns into the next image to step on
        stepped_on = "sample" if config.prediction_type == "change" else config.prediction_type
        self.scheduler = scheduler or DDIMScheduler(
            num_train_timesteps=config.num_train_timesteps, prediction_type=stepped_on,
            # trailing spacing reaches t = T at the first of few steps (Lin et al. 2024)
            timestep_spacing="trailing", clip_sample=True,
        )
        dtype = resolve_dtype(config.dtype)
        self.unet.to(self.device).eval()
        if dtype != self.unet.dtype:  # a no-op cast would still make diffusers warn
            self.unet.to(dtype)

    def parameters(self):
        return self.unet.parameters()

    def predict(self, noisy: torch.Tensor, current: torch.Tensor, timesteps: torch.Tensor,
                labels: torch.Tensor) -> torch.Tensor:
        """What the scheduler steps on (`self.scheduler.config.prediction_type`) for noisy next
        images at `timesteps`: the noise, the velocity or the next image itself."""
        x = torch.cat([noisy, current], dim=1).to(self.unet.dtype)  # (B, 6, H, W)
        output = self.unet(x, timesteps, encoder_hidden_states=None, class_labels=labels).sample.float()
        return current + output if self.config.prediction_type == "change" else output  # (B, 3, H, W)

    def loss(self, images: np.ndarray, actions: Sequence[str], next_images: np.ndarray,
             generator: torch.Generator | None = None) -> torch.Tensor:
        """Diffusion objective: MSE of the prediction (by default the next image, as the current one
        plus the predicted change) at random timesteps.

        With probability `cond_dropout` an action is replaced by the null action, which
        teaches the unconditional prediction that classifier-free guidance needs. The pixels the
        action changes weigh `changed_weight` each, the others 1.
        """
        current = to_float_images(images, self.device)  # (B, 3, H, W)
        target_images = to_float_images(next_images, self.device)  # (B, 3, H, W)
        batch = current.shape[0]
        noise = torch.randn(target_images.shape, generator=generator).to(self.device)  # (B, 3, H, W)
        timesteps = torch.randint(0, self.config.num_train_timesteps, (batch,), generator=generator).to(self.device)
        drop = torch.rand(batch, generator=generator).to(self.device) < self.config.cond_dropout  # (B,)
        labels = action_ids(actions, self.device).masked_fill(drop, NULL_ACTION)  # (B,)
        noisy = self.scheduler.add_noise(target_images, noise, timesteps)  # (B, 3, H, W)
        prediction = self.predict(noisy, current, timesteps, labels)  # (B, 3, H, W)
        target = {"epsilon": noise, "sample": target_images}.get(self.scheduler.config.prediction_type)
        if target is None:
            target = self.scheduler.get_velocity(target_images, noise, timesteps)
        if self.config.changed_weight == 1:
            return F.mse_loss(prediction, target)
        changed = (target_images - current).abs().amax(1, keepdim=True) > 2 * CHANGED_LEVEL / 255  # (B, 1, H, W)
        weights = 1 + (self.config.changed_weight - 1) * changed.float()  # (B, 1, H, W)
        return (weights * (prediction - target) ** 2).mean() / weights.mean()

    @torch.no_grad()
    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None, goal_images: np.ndarray | None = None) -> np.ndarray:
        """DDIM sampling in `num_inference_steps` steps, guided by `guidance_scale` when > 1."""
        current = to_float_images(images, self.device)  # (B, 3, H, W)
        if len(actions) != current.shape[0]:
            raise ValueError(f"{len(actions)} actions for {current.shape[0]} images")
        labels = action_ids(actions, self.device)  # (B,)
        guided = self.config.guidance_scale > 1
        if guided:  # conditional and unconditional predictions in one batch
            current = torch.cat([current, current])  # (2B, 3, H, W)
            labels = torch.cat([labels, torch.full_like(labels, NULL_ACTION)])  # (2B,)
        sample = torch.randn((len(actions), *current.shape[1:]), generator=generator).to(self.device)  # (B, 3, H, W)
        self.scheduler.set_timesteps(self.config.num_inference_steps, device=self.device)
        for t in self.scheduler.timesteps:
            model_input = torch.cat([sample, sample]) if guided else sample
            prediction = self.predict(model_input, current, t.expand(len(model_input)), labels)
            if guided:
                conditional, unconditional = prediction.chunk(2)  # (B, 3, H, W) each
                prediction = unconditional + self.config.guidance_scale * (conditional - unconditional)
            sample = self.scheduler.step(prediction, t, sample).prev_sample  # (B, 3, H, W)
        return to_uint8_images(sample)

    def save_pretrained(self, path: str | Path) -> None:
        """Write `unet/` and `scheduler/` (diffusers layout, safetensors) and the DynamicsConfig."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.unet.save_pretrained(path / "unet")
        self.scheduler.save_pretrained(path / "scheduler")
        save_config(self.config, path)

    @classmethod
    def from_pretrained(cls, path: str | Path, device: str | torch.device | None = None,
                        run: DynamicsConfig | None = None) -> "DiffusionDynamics":
        """Load a directory written by `save_pretrained`, sampling as `run` says when given (its
        `INFERENCE_FIELDS`: steps, guidance, dtype; the architecture stays the trained one).
        Missing or damaged files name the path. The weights load straight into the sampling
        dtype: a cast after loading would make diffusers warn, and one from a lower precision
        would lose the saved float32 weights' precision."""
        path = require_dir(path, CONFIG_FILE, "unet/config.json", "unet/diffusion_pytorch_model.safetensors")
        config = load_config_section(DynamicsConfig, path)
        config = with_inference_fields(config, run) if run else config
        try:
            unet = UNet2DConditionModel.from_pretrained(path / "unet", torch_dtype=resolve_dtype(config.dtype))
            scheduler = DDIMScheduler.from_pretrained(path / "scheduler")
        except Exception as error:  # diffusers raises OSError, ValueError or safetensors errors
            raise ValueError(f"corrupt dynamics checkpoint {path}: {error}") from error
        return cls(config, device=device, unet=unet, scheduler=scheduler)
