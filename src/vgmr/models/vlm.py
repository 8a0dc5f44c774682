"""The VLM policy: a `LlavaForConditionalGeneration` that proposes and reflects on actions.

At `smoke`/`default` the LLaVA is built from `VLMConfig` (CLIP vision tower + Llama
decoder, word-level tokenizer) and trained from scratch; at `paper` scale the same class
loads a local LLaVA-1.5 checkpoint directory with its own tokenizer and image processor.

One batching function serves training and inference: `build_inputs(contexts, answers)`
left-pads every row (so the prompt always ends at the same position and generation can
append), computes positions from the attention mask, and masks labels to -100 outside the
answer. Images are turned into LLaVA patch features and scattered into the token
embeddings here (`embed`), not inside `generate`, because beam search repeats every input
row W times and cannot repeat a row's 2-3 images along with it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from transformers import (
    AutoImageProcessor,
    AutoTokenizer,
    CLIPImageProcessorPil,
    CLIPVisionConfig,
    CLIPVisionModel,
    LlamaConfig,
    LlavaConfig,
    LlavaForConditionalGeneration,
)

from vgmr.config import VLMConfig
from vgmr.env.actions import all_actions
from vgmr.models.common import (
    CONFIG_FILE,
    load_config_section,
    require_dir,
    resolve_device,
    resolve_dtype,
    save_config,
    seeded,
)
from vgmr.models.prompts import IMAGE, Context, render_prompt
from vgmr.models.tokenizer import build_tokenizer

IGNORE = -100  # label of tokens the loss skips (prompt and padding)


@dataclass
class Proposal:
    """The top-W actions of one context, best first, with sequence log-probabilities.

    A log-probability sums the model's log-probs of the answer tokens and the end token,
    under the unconstrained distribution (so mass on malformed outputs counts as lost).
    """

    actions: list[str]
    log_probs: list[float]


def _build_llava(config: VLMConfig, image_token_id: int, vocab_size: int, pad_id: int, eos_id: int):
    """A from-scratch LLaVA: CLIP vision tower, 2-layer projector, Llama decoder."""
    vision = CLIPVisionConfig(
        hidden_size=config.vision_width, intermediate_size=4 * config.vision_width,
        num_hidden_layers=config.vision_layers, num_attention_heads=config.vision_heads,
        image_size=config.image_size, patch_size=config.patch_size, projection_dim=config.vision_width,
    )
    text = LlamaConfig(
        vocab_size=vocab_size, hidden_size=config.text_width, intermediate_size=4 * config.text_width,
        num_hidden_layers=config.text_layers, num_attention_heads=config.text_heads,
        num_key_value_heads=config.text_heads, max_position_embeddings=1024,
        pad_token_id=pad_id, eos_token_id=eos_id, bos_token_id=None, tie_word_embeddings=False,
    )
    patches = (config.image_size // config.patch_size) ** 2
    llava = LlavaConfig(
        vision_config=vision, text_config=text, image_token_index=image_token_id, image_seq_length=patches,
        # The last vision layer (LLaVA-1.5 takes the penultimate one of a pre-trained CLIP;
        # a tower trained from scratch would leave its last layer unused) without CLS.
        vision_feature_layer=-1, vision_feature_select_strategy="default",
    )
    return LlavaForConditionalGeneration(llava)


class VLMPolicy:
    """Proposal and reflection with one LLaVA (`.model`), its tokenizer and image processor."""

    def __init__(self, config: VLMConfig, seed: int = 0, device: str | torch.device | None = None):
        self.config = config
        self.device = resolve_device(device)
        if config.pretrained_dir:
            self._load(Path(config.pretrained_dir))
        else:
            self.tokenizer = build_tokenizer()
            # The env's images already have the tower's size: normalise only, no resize or crop.
            self.image_processor = CLIPImageProcessorPil(do_resize=False, do_center_crop=False)
            with seeded(seed):
                self.model = _build_llava(
                    config, self.tokenizer.convert_tokens_to_ids(IMAGE), len(self.tokenizer),
                    self.tokenizer.pad_token_id, self.tokenizer.eos_token_id,
                )
        self.model.to(self.device, resolve_dtype(config.dtype)).eval()
        self.model.generation_config.pad_token_id = self.tokenizer.pad_token_id
        self.model.generation_config.eos_token_id = self.tokenizer.eos_token_id
        self.tokenizer.padding_side = "left"
        self._tries: dict[tuple[str, ...], dict[tuple[int, ...], list[int]]] = {}

    def _load(self, path: Path) -> None:
        require_dir(path, "config.json")
        if not any(path.glob("*.safetensors*")):
            raise FileNotFoundError(f"checkpoint {path} has no *.safetensors weights")
        try:
            self.model = LlavaForConditionalGeneration.from_pretrained(path, dtype=resolve_dtype(self.config.dtype))
            self.tokenizer = AutoTokenizer.from_pretrained(path)
            self.image_processor = AutoImageProcessor.from_pretrained(path)
        except Exception as error:  # OSError, ValueError or a SafetensorError for a damaged file
            raise ValueError(f"cannot load the LLaVA checkpoint {path}: {error}") from error
        if self.tokenizer.pad_token_id is None:  # LLaVA-1.5 tokenizers may ship without one
            self.tokenizer.pad_token = self.tokenizer.unk_token or self.tokenizer.eos_token

    # ----------------------------------------------------------------- checkpoints
    def save_pretrained(self, path: str | Path) -> None:
        """Write model (safetensors + config.json), tokenizer, image processor and VLMConfig to `path`."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        self.model.save_pretrained(path)
        self.tokenizer.save_pretrained(path)
        self.image_processor.save_pretrained(path)
        save_config(dataclasses.replace(self.config, pretrained_dir=""), path)

    @classmethod
    def from_pretrained(cls, path: str | Path, config: VLMConfig | None = None,
                        device: str | torch.device | None = None) -> "VLMPolicy":
        """Load a directory written by `save_pretrained`, or a plain HF LLaVA-1.5 directory.

        A plain LLaVA directory has no VLMConfig: `config` (or the defaults) supplies the
        prompt settings, and the architecture comes from the checkpoint.
        """
        path = require_dir(path)
        if config is None:
            config = load_config_section(VLMConfig, path) if (path / CONFIG_FILE).exists() else VLMConfig()
        return cls(dataclasses.replace(config, pretrained_dir=str(path)), device=device)

    @property
    def vision_tower(self) -> torch.nn.Module:
        """The LLaVA's vision tower (a `CLIPVisionModel` for the models this project builds)."""
        return self.model.model.vision_tower

    def load_vision_tower(self, path: str | Path) -> None:
        """Start from a pre-trained vision tower (`vgmr.training.vision` writes one to `path`)."""
        tower = CLIPVisionModel.from_pretrained(require_dir(path, "config.json"))
        self.vision_tower.load_state_dict(tower.state_dict())

    # ----------------------------------------------------------------- batching
    @property
    def num_image_tokens(self) -> int:
        """Placeholder tokens per image: one per patch (plus CLS under the "full" strategy)."""
        vision = self.model.config.vision_config
        patches = (vision.image_size // vision.patch_size) ** 2
        return patches + int(self.model.config.vision_feature_select_strategy == "full")

    def _prompt_ids(self, context: Context) -> list[int]:
        image_token = self.tokenizer.convert_ids_to_tokens(self.model.config.image_token_id)
        text = self.config.prompt_format.format(prompt=render_prompt(context, self.config.history_len))
        return self.tokenizer(text.replace(IMAGE, image_token * self.num_image_tokens)).input_ids

    def answer_ids(self, answer: str) -> list[int]:
        """Token ids of an answer as the model must emit it: the action's words, then the end token."""
        return self.tokenizer(answer, add_special_tokens=False).input_ids + [self.tokenizer.eos_token_id]

    def _batch(self, contexts: list[Context], answers: list[list[int]] | None) -> dict[str, torch.Tensor]:
        prompts = [self._prompt_ids(context) for context in contexts]
        answers = answers if answers is not None else [[] for _ in contexts]
        if len(answers) != len(contexts):
            raise ValueError(f"{len(answers)} answers for {len(contexts)} contexts")
        rows = [prompt + answer for prompt, answer in zip(prompts, answers)]
        width = max(len(row) for row in rows)
        input_ids = torch.full((len(rows), width), self.tokenizer.pad_token_id)  # (B, T)
        labels = torch.full((len(rows), width), IGNORE)  # (B, T)
        for i, (prompt, answer) in enumerate(zip(prompts, answers)):
            start = width - len(prompt) - len(answer)  # left padding: every row ends at T-1
            input_ids[i, start:] = torch.tensor(prompt + answer)
            if answer:
                labels[i, width - len(answer):] = torch.tensor(answer)
        attention_mask = (torch.arange(width) >= (width - torch.tensor([len(r) for r in rows]))[:, None]).long()
        position_ids = (attention_mask.cumsum(-1) - 1).clamp(min=0)  # (B, T), as generate computes them
        pixel_values = self.pixel_values([image for context in contexts for image in context.images()])
        batch = dict(input_ids=input_ids, attention_mask=attention_mask, position_ids=position_ids, labels=labels)
        return {key: value.to(self.device) for key, value in batch.items()} | {"pixel_values": pixel_values}

    def pixel_values(self, images: list[np.ndarray]) -> torch.Tensor:
        """The vision tower's input for uint8 (H, W, 3) images: (N, 3, S, S) on the policy's device."""
        pixel_values = self.image_processor(images=images, return_tensors="pt").pixel_values  # (N, 3, S, S)
        tower = self.model.config.vision_config.image_size
        if pixel_values.shape[-2:] != (tower, tower):
            raise ValueError(f"images of {tuple(pixel_values.shape[-2:])} px reach a vision tower of {tower} px: "
                             "set vlm.image_size to env.image_size")
        return pixel_values.to(self.device)

    def build_inputs(self, contexts: list[Context], answers: list[str] | None = None) -> dict[str, torch.Tensor]:
        """Tensors for `contexts` (and answers to train on): input_ids, attention_mask,
        position_ids, pixel_values (images of all contexts, in prompt order) and labels
        (-100 except on the answer tokens and the end token)."""
        answer_ids = None if answers is None else [self.answer_ids(answer) for answer in answers]
        return self._batch(contexts, answer_ids)

    def embed(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Token embeddings with the image features in place of the image tokens, (B, T, D)."""
        embeds = self.model.get_input_embeddings()(batch["input_ids"])  # (B, T, D)
        pixel_values = batch["pixel_values"].to(embeds.dtype)
        features = self.model.get_image_features(pixel_values=pixel_values).pooler_output
        features = torch.cat(list(features)).to(embeds.dtype)  # (N_img * n_patches, D)
        mask = (batch["input_ids"] == self.model.config.image_token_id).unsqueeze(-1)  # (B, T, 1)
        if int(mask.sum()) * embeds.shape[-1] != features.numel():
            raise ValueError(f"{int(mask.sum())} image tokens for {features.shape[0]} image features")
        return embeds.masked_scatter(mask, features)

    def _forward(self, batch: dict[str, torch.Tensor], **kwargs):
        return self.model(inputs_embeds=self.embed(batch), attention_mask=batch["attention_mask"],
                          position_ids=batch["position_ids"], **kwargs)

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Mean cross-entropy of the answer tokens of a `build_inputs` batch with answers."""
        return self._forward(batch, labels=batch["labels"]).loss

    # ----------------------------------------------------------------- constrained decoding
    def _trie(self, colors: list[str]) -> dict[tuple[int, ...], list[int]]:
        """Prefix -> allowed next tokens, over every well-formed action of `colors`."""
        key = tuple(colors)
        if key not in self._tries:
            trie: dict[tuple[int, ...], set[int]] = {}
            for action in all_actions(list(colors)):
                ids = self.answer_ids(action)
                for cut in range(len(ids)):
                    trie.setdefault(tuple(ids[:cut]), set()).add(ids[cut])
            self._tries[key] = {prefix: sorted(tokens) for prefix, tokens in trie.items()}
        return self._tries[key]

    def allowed_next_tokens(self, colors: list[str], prefix: list[int]) -> list[int]:
        """Tokens that extend `prefix` towards a well-formed action of `colors` (the end token once complete)."""
        return self._trie(colors).get(tuple(prefix), [self.tokenizer.eos_token_id])

    def decode_action(self, ids: list[int] | torch.Tensor) -> str:
        """Answer token ids -> action text (special tokens dropped)."""
        return self.tokenizer.decode(ids, skip_special_tokens=True).strip()

    @torch.no_grad()
    def propose(self, contexts: list[Context], width: int | None = None) -> list[Proposal]:
        """Top-`width` (default W = config.num_candidates) well-formed actions per context.

        Beam search through `generate`, constrained by `prefix_allowed_tokens_fn` to the
        actions over each context's own colours; no length penalty, so scores are summed
        log-probabilities and a 1-token "done" competes fairly with 3-token actions.
        """
        if not all(context.colors for context in contexts):
            raise ValueError("every context needs the task's colours to constrain its proposals")
        width = width or self.config.num_candidates
        width = min(width, *(len(all_actions(list(c.colors))) for c in contexts))
        batch = self.build_inputs(contexts)

        def allowed(batch_id: int, generated: torch.Tensor) -> list[int]:
            # inputs_embeds-only generation: `generated` holds just the new tokens
            return self.allowed_next_tokens(contexts[batch_id].colors, generated.tolist())

        longest = max(len(self.answer_ids(a)) for c in contexts for a in all_actions(list(c.colors)))
        out = self.model.generate(
            # at least 2 beams: one would be greedy search, which reports no sequence scores
            inputs_embeds=self.embed(batch), attention_mask=batch["attention_mask"],
            num_beams=max(width, 2), num_return_sequences=width, max_new_tokens=longest, do_sample=False,
            length_penalty=0.0, early_stopping=True, prefix_allowed_tokens_fn=allowed,
            output_scores=True, return_dict_in_generate=True,
        )
        sequences = out.sequences.view(len(contexts), width, -1)  # (B, W, L)
        scores = out.sequences_scores.view(len(contexts), width)  # (B, W), best first
        return [Proposal([self.decode_action(seq) for seq in rows], row_scores.tolist())
                for rows, row_scores in zip(sequences, scores)]

    @torch.no_grad()
    def describe(self, contexts: list[Context], max_new_tokens: int = 64) -> list[str]:
        """Greedy free-text answers to describe contexts (`Context(describe=True)`): what
        the vision tower reads off the images, to check against `describe_scene`."""
        if not all(context.kind == "describe" for context in contexts):
            raise ValueError("describe takes describe contexts only (Context(..., describe=True))")
        batch = self.build_inputs(contexts)
        out = self.model.generate(inputs_embeds=self.embed(batch), attention_mask=batch["attention_mask"],
                                  max_new_tokens=max_new_tokens, do_sample=False)
        # out: (B, L) new tokens only, as generate returns them when given inputs_embeds alone
        return [self.decode_action(row) for row in out]

    @torch.no_grad()
    def hidden_state(self, contexts: list[Context], actions: list[str] | None = None) -> torch.Tensor:
        """Last-layer hidden state of the last output token of the proposal, (B, D).

        `actions` defaults to each context's top proposal. The state taken is the one at the
        answer's last word, which emits the end token: the state that has read the whole
        answer and decides it is complete (what `generate` reports at its final step).
        """
        if actions is None:
            actions = [proposal.actions[0] for proposal in self.propose(contexts, width=1)]
        batch = self.build_inputs(contexts, actions)
        hidden = self._forward(batch, output_hidden_states=True).hidden_states[-1]  # (B, T, D)
        return hidden[:, -2].float()  # left-padded rows all end with the end token at T-1

    @torch.no_grad()
    def next_token_logits(self, contexts: list[Context], prefixes: list[list[int]]) -> torch.Tensor:
        """Logits of the next answer token after `prefixes` (answer ids so far), (B, V).

        The building block of aggregated decoding over K reflect contexts (eqs. 3-4).
        """
        batch = self._batch(contexts, [list(prefix) for prefix in prefixes])
        return self._forward(batch, logits_to_keep=1).logits[:, -1].float()  # (B, V)
