"""The paper-scale dynamics: InstructPix2Pix, loaded from a local pipeline directory.

The action text is the edit instruction and the current image the image to edit
(Brooks et al. 2023). `imagine` has the `Dynamics` signature of `vgmr.models.dynamics`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from PIL import Image

from vgmr.config import DynamicsConfig
from vgmr.models.common import require_dir, resolve_device, resolve_dtype


class InstructPix2PixDynamics:
    """`StableDiffusionInstructPix2PixPipeline` (`.pipeline`) from `config.pretrained_dir`."""

    def __init__(self, config: DynamicsConfig, device: str | torch.device | None = None):
        self.config = config
        self.device = resolve_device(device)
        path = require_dir(config.pretrained_dir, "model_index.json")
        # Imported here: diffusers' Stable Diffusion pipelines pull in transformers' CLIP image
        # processors, which warn on every import where torchvision is absent (the CPU build).
        from diffusers import StableDiffusionInstructPix2PixPipeline

        try:
            pipeline = StableDiffusionInstructPix2PixPipeline.from_pretrained(
                path, dtype=resolve_dtype(config.dtype), safety_checker=None, requires_safety_checker=False,
            )
        except Exception as error:  # diffusers raises OSError, ValueError or safetensors errors
            raise ValueError(f"cannot load the InstructPix2Pix pipeline {path}: {error}") from error
        self.pipeline = pipeline.to(self.device)
        self.pipeline.set_progress_bar_config(disable=True)

    @classmethod
    def from_pretrained(cls, path: str | Path, config: DynamicsConfig | None = None,
                        device: str | torch.device | None = None) -> "InstructPix2PixDynamics":
        return cls(dataclasses.replace(config or DynamicsConfig(), pretrained_dir=str(path)), device=device)

    def save_pretrained(self, path: str | Path) -> None:
        """Write the whole pipeline (diffusers layout, safetensors) to `path`."""
        self.pipeline.save_pretrained(path)

    @torch.no_grad()
    def imagine(self, images: np.ndarray, actions: Sequence[str], states: Sequence[Any] | None = None,
                generator: torch.Generator | None = None, goal_images: np.ndarray | None = None) -> np.ndarray:
        """Edit each current image (uint8 (B, H, W, 3)) by its action text; same size out."""
        if len(actions) != len(images):
            raise ValueError(f"{len(actions)} actions for {len(images)} images")
        result = self.pipeline(
            prompt=list(actions), image=[Image.fromarray(np.asarray(image)) for image in images],
            num_inference_steps=self.config.num_inference_steps, guidance_scale=self.config.guidance_scale,
            image_guidance_scale=self.config.image_guidance_scale, generator=generator, output_type="np",
        ).images  # (B, H, W, 3) floats in [0, 1]
        return (np.asarray(result) * 255).round().clip(0, 255).astype(np.uint8)
