"""Image degradations for training: what a model reads in imagined frames that true frames lack."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

CHUNK = 512
"""images blurred at once, so that the float copies of a large set stay small"""


def gaussian_blur(images: np.ndarray, sigma: float) -> np.ndarray:
    """uint8 (N, H, W, 3) images blurred by a separable Gaussian of `sigma` pixels, uint8 (N, H, W, 3).

    The UNet's imagined frames are blurred versions of the board (`experiments/critic_degraded`)."""
    if sigma <= 0:
        return images
    radius = max(1, int(3 * sigma))
    taps = torch.exp(-torch.arange(-radius, radius + 1, dtype=torch.float32) ** 2 / (2 * sigma ** 2))
    taps = (taps / taps.sum()).view(1, 1, 1, -1).repeat(3, 1, 1, 1)  # (3, 1, 1, 2r + 1)
    out = []
    for at in range(0, len(images), CHUNK):
        x = torch.from_numpy(np.ascontiguousarray(images[at:at + CHUNK])).permute(0, 3, 1, 2).float()  # (n, 3, H, W)
        x = F.conv2d(F.pad(x, (radius, radius, 0, 0), mode="replicate"), taps, groups=3)
        x = F.conv2d(F.pad(x, (0, 0, radius, radius), mode="replicate"), taps.transpose(2, 3), groups=3)
        out.append(x.round().clamp(0, 255).byte().permute(0, 2, 3, 1).numpy())
    return np.concatenate(out) if out else images
