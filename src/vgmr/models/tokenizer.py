"""The word-level tokenizer of the from-scratch VLM, built with `tokenizers`.

One token per word of the prompt vocabulary: template words, the colours, the verb words,
the numbers the feedback can write, punctuation, plus special tokens (pad, unk, eos, the
image placeholder). A word-level vocabulary keeps every action a few tokens long
("pick up red" = 3 tokens), which keeps both training and constrained decoding cheap.
"""

from __future__ import annotations

from tokenizers import Tokenizer, models, normalizers, pre_tokenizers
from transformers import PreTrainedTokenizerFast

from vgmr.env.actions import COLORS, DONE, VERBS
from vgmr.models.prompts import IMAGE, prompt_words

PAD, UNK, EOS = "<pad>", "<unk>", "</s>"
SPECIAL_TOKENS = (PAD, UNK, EOS, IMAGE)


def vocabulary() -> list[str]:
    """Special tokens first (fixed ids 0-3), then the sorted words."""
    words = set(prompt_words()) | set(COLORS) | {DONE}
    for verb in VERBS:
        words.update(verb.split())
    return [*SPECIAL_TOKENS, *sorted(words - set(SPECIAL_TOKENS))]


def build_tokenizer() -> PreTrainedTokenizerFast:
    """A `PreTrainedTokenizerFast` over `vocabulary()`; lower-cases and splits on spaces and punctuation."""
    vocab = {word: index for index, word in enumerate(vocabulary())}
    core = Tokenizer(models.WordLevel(vocab=vocab, unk_token=UNK))
    core.normalizer = normalizers.Lowercase()
    # The image placeholder is a special token, so the pre-tokenizer never splits "<image>".
    core.pre_tokenizer = pre_tokenizers.Whitespace()
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=core, pad_token=PAD, unk_token=UNK, eos_token=EOS, padding_side="left",
    )
    tokenizer.add_special_tokens({"additional_special_tokens": [IMAGE]})
    return tokenizer
