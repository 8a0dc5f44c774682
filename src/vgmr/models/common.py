"""Helpers shared by the models: device choice, seeded construction, checkpoint files.

A checkpoint is a directory holding weights as safetensors and the component's config
section as JSON (`CONFIG_FILE`). Reading one that is missing or damaged raises an error
naming the path, never a bare KeyError from deep inside a library.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from pathlib import Path
from typing import Any, Iterator, TypeVar

import numpy as np
import torch
from safetensors.torch import load_file, save_file

CONFIG_FILE = "vgmr_config.json"
WEIGHTS_FILE = "model.safetensors"

T = TypeVar("T")


def resolve_device(device: str | torch.device | None = None) -> torch.device:
    """`device`, or CUDA when present and CPU otherwise."""
    if device is not None:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def resolve_dtype(name: str) -> torch.dtype:
    """A torch dtype from its config name ("float32", "bfloat16", "float16")."""
    dtype = getattr(torch, name, None)
    if not isinstance(dtype, torch.dtype):
        raise ValueError(f"unknown dtype {name!r}; allowed: float32, bfloat16, float16")
    return dtype


@contextlib.contextmanager
def seeded(seed: int) -> Iterator[None]:
    """Run the block under `torch.manual_seed(seed)` without disturbing the caller's RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def to_uint8_images(images: torch.Tensor) -> np.ndarray:
    """Float images in [-1, 1], (B, 3, H, W) -> uint8 (B, H, W, 3)."""
    pixels = ((images.float().clamp(-1, 1) + 1) * 127.5).round()  # (B, 3, H, W) in [0, 255]
    return pixels.permute(0, 2, 3, 1).to(torch.uint8).cpu().numpy()


def to_float_images(images: np.ndarray | list[np.ndarray], device: torch.device) -> torch.Tensor:
    """uint8 images (B, H, W, 3) -> float (B, 3, H, W) in [-1, 1] on `device`."""
    array = np.stack([np.asarray(image) for image in images])
    if array.dtype != np.uint8 or array.ndim != 4 or array.shape[-1] != 3:
        raise ValueError(f"expected uint8 images (B, H, W, 3), got {array.dtype} {array.shape}")
    pixels = torch.from_numpy(array).to(device)  # (B, H, W, 3)
    return pixels.permute(0, 3, 1, 2).float() / 127.5 - 1.0  # (B, 3, H, W)


def require_dir(path: str | Path, *files: str) -> Path:
    """`path` as a Path, checking that it is a directory holding `files`."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"checkpoint directory not found: {path}")
    for name in files:
        if not (path / name).is_file():
            raise FileNotFoundError(f"checkpoint {path} has no {name} (expected {path / name})")
    return path


def save_config(config: Any, path: str | Path) -> None:
    """Write a config dataclass as `CONFIG_FILE` inside the directory `path`."""
    Path(path, CONFIG_FILE).write_text(json.dumps(dataclasses.asdict(config), indent=2, sort_keys=True))


def load_config_section(cls: type[T], path: str | Path) -> T:
    """Read the config dataclass `cls` from `CONFIG_FILE` in `path`, naming the path on failure."""
    file = require_dir(path, CONFIG_FILE) / CONFIG_FILE
    try:
        data = json.loads(file.read_text())
        return cls(**data)
    except (json.JSONDecodeError, TypeError, UnicodeDecodeError) as error:
        raise ValueError(f"corrupt checkpoint config {file}: {error}") from error


def save_weights(module: torch.nn.Module, path: str | Path) -> None:
    """Write `module`'s state dict as safetensors `WEIGHTS_FILE` in the directory `path`."""
    state = {name: tensor.detach().cpu().contiguous() for name, tensor in module.state_dict().items()}
    save_file(state, str(Path(path, WEIGHTS_FILE)))


def load_weights(module: torch.nn.Module, path: str | Path) -> None:
    """Load `WEIGHTS_FILE` from `path` into `module` strictly, naming the path on failure."""
    file = require_dir(path, WEIGHTS_FILE) / WEIGHTS_FILE
    try:
        state = load_file(str(file))
        module.load_state_dict(state, strict=True)
    except Exception as error:  # safetensors and torch raise several types for a damaged file
        raise ValueError(f"corrupt or mismatched checkpoint weights {file}: {error}") from error


class CheckpointedModule(torch.nn.Module):
    """`save_pretrained` / `from_pretrained` for a module built as `cls(config, device=...)`.

    Subclasses set `config_class`, the config dataclass stored beside the weights.
    """

    config_class: type
    config: Any

    def save_pretrained(self, path: str | Path) -> None:
        """Write `model.safetensors` and the config as JSON into the directory `path`."""
        Path(path).mkdir(parents=True, exist_ok=True)
        save_weights(self, path)
        save_config(self.config, path)

    @classmethod
    def from_pretrained(cls, path: str | Path, device: str | torch.device | None = None):
        """Load a directory written by `save_pretrained`; missing or damaged files name the path."""
        module = cls(load_config_section(cls.config_class, path), device="cpu")
        load_weights(module, path)
        return module.to(resolve_device(device)).eval()
