"""What a (goal image, current image) pair shows, piece by piece: the vision stage's head as a model.

`vgmr.training.vision` trains the VLM's vision tower with this head on per-piece labels, and
saves the head beside the tower. For every palette colour the head reads, from the goal image,
which pieces must go in before it (the dependency DAG), and from the current image its
placement. The order is what the validity model does not read (it accepts most insertions the
env refuses for the order), so `RefusalGate` asks this model whether an insertion is refused
for the order (a piece that must go in before it is still out, or one that must go in after it
is already in: `vgmr.env.rules.can_insert`), and whether the piece is in the hand upright.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from vgmr.config import VLMConfig
from vgmr.env import COLORS, parse_action
from vgmr.models.vlm import VLMPolicy

PLACEMENT_CLASSES = ("absent", "inserted", "upright", "lying", "held upright", "held lying")
"""what the current-image head tells apart for each palette colour (a held piece's orientation
decides between reorient and insert, so it is a class of its own)"""
HEAD_FILE = "perception_head.safetensors"
COLOR_INDEX = {color: i for i, color in enumerate(COLORS)}


class PerceptionHead(torch.nn.Module):
    """One learnt query per palette colour reads both images' patch tokens (two cross-attention
    layers, as a language model reads them after the projector); each colour's state then
    gives its placement and blocking logits, and each pair of states the "before" logit.

    Attention over tokens, rather than an MLP on the flattened grid, is what lets the labels
    generalise to new boards: with 1,800 training boards a flattened head read the held-out
    boards' dependency pairs at chance (README, probes).
    """

    def __init__(self, width: int, n_colors: int, heads: int):
        super().__init__()
        self.queries = torch.nn.Parameter(0.02 * torch.randn(n_colors, width))
        self.source = torch.nn.Parameter(0.02 * torch.randn(2, width))  # goal image or current image
        self.read = torch.nn.ModuleList(torch.nn.MultiheadAttention(width, heads, batch_first=True) for _ in range(2))
        self.mlp = torch.nn.Sequential(torch.nn.Linear(width, 2 * width), torch.nn.GELU(),
                                       torch.nn.Linear(2 * width, width))
        self.pair = torch.nn.Sequential(torch.nn.Linear(2 * width, 2 * width), torch.nn.GELU(),
                                        torch.nn.Linear(2 * width, 1))
        self.piece = torch.nn.Linear(width, len(PLACEMENT_CLASSES) + 1)

    def forward(self, goal: torch.Tensor, current: torch.Tensor) -> tuple[torch.Tensor, ...]:
        tokens = torch.cat([goal + self.source[0], current + self.source[1]], 1)  # (B, 2P, W)
        state = self.queries.expand(len(goal), -1, -1)  # (B, C, W)
        for attention in self.read:
            state = state + attention(state, tokens, tokens, need_weights=False)[0]
        state = state + self.mlp(state)  # (B, C, W)
        n = state.shape[1]
        pairs = torch.cat([state[:, :, None].expand(-1, -1, n, -1), state[:, None].expand(-1, n, -1, -1)], -1)
        before = self.pair(pairs).squeeze(-1)  # (B, C, C): row i must go in before column j
        piece = self.piece(state)  # (B, C, placements + 1)
        return before, piece[..., :-1], piece[..., -1]


class Perception(torch.nn.Module):
    """A VLM's vision tower and a `PerceptionHead` on its patch tokens."""

    def __init__(self, policy: VLMPolicy):
        super().__init__()
        self.tower = policy.vision_tower
        self._policy = policy  # not a Module: kept out of the parameter tree
        vision = self.tower.config
        self.head = PerceptionHead(vision.hidden_size, len(COLORS), vision.num_attention_heads)

    @classmethod
    def from_pretrained(cls, path: str | Path, config: VLMConfig) -> Perception:
        """The tower and head the vision stage saved to `path`, on a policy built from `config`."""
        perception = cls(VLMPolicy(config))
        perception.load_pretrained(Path(path))
        return perception.eval()

    def _tokens(self, images: np.ndarray) -> torch.Tensor:
        pixels = self._policy.pixel_values(list(images))  # (B, 3, S, S)
        return self.tower(pixel_values=pixels).last_hidden_state[:, 1:]  # (B, P, W): the patches, as LLaVA takes them

    def predict(self, batch: dict[str, Any]) -> tuple[torch.Tensor, ...]:
        """Logits: before (B, C, C), placement (B, C, 6), blocking (B, C)."""
        return self.head(self._tokens(batch["goal_image"]), self._tokens(batch["image"]))

    @torch.no_grad()
    def accept_probabilities_by_order(self, images: np.ndarray, goal_images: np.ndarray,
                                      actions: Sequence[str], pick_ups: bool = False) -> np.ndarray:
        """float (B,): for `insert c`, the probability that the env accepts it (`vgmr.env.rules`): c is in
        the hand upright, no piece that must go in before c is out, and none that must go in after c
        is in; with `pick_ups`, for `pick up c` as well: the hand is empty, and c is not inserted or no
        piece that must go in after c is in (it would hold c in place). NaN for other actions, on which
        this model has no say.

        Each other colour counts as far as it is a piece of the task (not "absent"); the readings
        are taken as independent."""
        out = np.full(len(actions), np.nan)
        parsed = [parse_action(action) for action in actions]
        verbs = ("insert", "pick up") if pick_ups else ("insert",)
        asked = [i for i, action in enumerate(parsed) if action.verb in verbs]
        if not asked:
            return out
        before, placement, _ = self.predict({"goal_image": goal_images[asked], "image": images[asked]})
        before = torch.sigmoid(before)  # (N, C, C)
        placement = torch.softmax(placement, -1)  # (N, C, 6)
        present = 1 - placement[..., PLACEMENT_CLASSES.index("absent")]  # (N, C)
        inside = placement[..., PLACEMENT_CLASSES.index("inserted")]  # (N, C)
        held_upright = placement[..., PLACEMENT_CLASSES.index("held upright")]  # (N, C)
        held = held_upright + placement[..., PLACEMENT_CLASSES.index("held lying")]  # (N, C)
        for row, i in enumerate(asked):
            c = COLOR_INDEX[parsed[i].color]
            successor_in = before[row, c, :] * inside[row]  # (C,)
            if parsed[i].verb == "pick up":
                free = torch.cat([1 - successor_in[:c], 1 - successor_in[c + 1:]]).prod()
                out[i] = float((1 - held[row]).prod() * (1 - inside[row, c] * (1 - free)))
                continue
            predecessor_out = present[row] * before[row, :, c] * (1 - inside[row])  # (C,)
            allowed = (1 - predecessor_out) * (1 - successor_in)  # (C,)
            out[i] = float(held_upright[row, c] * torch.cat([allowed[:c], allowed[c + 1:]]).prod())
        return out

    def save_pretrained(self, path: Path) -> None:
        """The tower as a `CLIPVisionModel` directory, plus the head."""
        self.tower.save_pretrained(path)
        save_file({k: v.contiguous() for k, v in self.head.state_dict().items()}, str(Path(path) / HEAD_FILE))

    def load_pretrained(self, path: Path) -> None:
        self._policy.load_vision_tower(path)  # the tower is the policy's own
        self.head.load_state_dict(load_file(str(Path(path) / HEAD_FILE)))
