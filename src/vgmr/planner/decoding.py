"""Multi-path aggregated decoding: the paper's eqs. 3-4 (section 3.3).

The K reflect contexts (one per imagined future path k, each with its critic
advantage Δd_k in the prompt) are decoded together: at every step each context
gives next-token scores f^k, `aggregate` merges them into one distribution, and
the token chosen from it is appended to all K contexts, so they advance in lock
step and keep their own KV caches.

`decode_aggregated` does this inside HF `generate` with `AggregatedLogitsProcessor`;
`decode_aggregated_sequential` is the slow reference (K separate forward passes,
no padding, no cache) that the tests hold the batched path to.

Order of logits processors (transformers 5, `GenerationMixin._get_logits_processor`):
the processors that `generate` builds itself (among them the
`PrefixConstrainedLogitsProcessor` made from `prefix_allowed_tokens_fn`, and any
per-row ones the model's generation config turns on, such as a repetition
penalty) run first, and custom `logits_processor` entries are appended after
them. The aggregation therefore sees the model's raw logits with the constraint
mask (-inf) already applied, which is what `aggregate` expects. Keep the
generation config free of other per-row processors: they would alter f^k.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence

import torch
from transformers import LogitsProcessor, LogitsProcessorList

AllowedTokensFn = Callable[[torch.Tensor], Sequence[int]]
"""Maps the tokens generated so far, (t,) shared by all contexts, to the allowed next tokens."""


def aggregate(
    logits: torch.Tensor,
    advantages: torch.Tensor | Sequence[float],
    n_base: int,
    sigma: float,
    alpha1: float,
    alpha2: float,
    gamma: float,
    tie_margin: float = 0.0,
    plausibility: float = 0.0,
) -> torch.Tensor:
    r"""Aggregate the next-token scores of K reflect contexts into one distribution.

    Args:
        logits: (K, V) float tensor, the scores f^k of context k (any float dtype;
            computed in float64, returned in `logits.dtype`). Entries may be -inf
            (tokens forbidden by constrained decoding) but the -inf mask must be
            the same in every row, and each row needs a finite entry; nan and +inf
            are rejected.
        advantages: (K,) Δd_k of each path (tensor or sequence of floats).
        n_base: N, the size of the base set, an integer in 1..K (else ValueError).
        sigma: σ, advantage threshold: a non-base path with Δd >= σ is promising.
        alpha1: α1, weight of the reference in complementary decoding.
        alpha2: α2, weight of the reference in contrastive decoding.
        gamma: γ, Jensen-Shannon divergence threshold (natural log, so JSD <= ln 2).
        tie_margin: paths whose Δd is within this margin of the best count as tied with it and
            rank by probability (lower index) before the rest; 0 is the paper's ranking. A
            learned critic's estimates never tie exactly, so without a margin its noise decides
            between paths it cannot tell apart.
        plausibility: β of the adaptive plausibility constraint of visual contrastive decoding
            (Leng et al. 2024): a contrastive combination keeps only tokens with
            p^k >= β max p^k, so that subtracting f^m cannot promote tokens the base path finds
            implausible; 0 is the paper's eq. 3.

    Returns:
        (V,) probabilities, non-negative, summing to 1; zero on masked tokens.

    Paths are ranked by Δd, descending, ties broken by lower index (see `split_paths`). S_base is the
    top N; each other path l is promising (S_ref^p) if Δd_l >= σ, else suboptimal
    (S_ref^n). With p^k = softmax(f^k), for k in S_base:

        promising j (complementary, sec. 3.3):   p^{k,j} = softmax(f^k + α1 f^j)
        suboptimal m (eq. 3):  p^{k,m} = softmax(f^k + α1 f^m)              if JSD(p^k, p^m) < γ
                                         softmax((1 + α2) f^k - α2 f^m)     otherwise

    and the result (eq. 4) is

        p = 1/|S_base| Σ_{k ∈ S_base} 1/|S_ref| Σ_{l ∈ S_ref} p^{k,l},   S_ref = S_ref^p ∪ S_ref^n.

    With no references (N = K) it is the mean of p^k over S_base. Masked tokens
    stay -inf inside every softmax: the combinations above would otherwise give
    nan there (-inf - -inf, or 0 * -inf when an α is 0).
    """
    f = _checked_logits(logits)  # (K, V) float64
    adv = _checked_advantages(advantages, f.shape[0])  # (K,) float64
    base, refs = split_paths(adv, n_base, tie_margin)
    masked = torch.isneginf(f[0])  # (V,) shared by all rows
    p = torch.softmax(f, dim=-1)  # (K, V)
    if not refs:
        return p[base].mean(dim=0).to(logits.dtype)  # (V,)
    total = torch.zeros_like(f[0])  # (V,)
    for k in base:
        pairs = []
        implausible = p[k] < plausibility * p[k].max()  # (V,) all False at β = 0
        for l in refs:
            if adv[l] >= sigma or js_divergence(p[k], p[l]) < gamma:
                z = (f[k] + alpha1 * f[l]).masked_fill(masked, -math.inf)  # (V,) complementary
            else:
                # (V,) contrastive
                z = ((1 + alpha2) * f[k] - alpha2 * f[l]).masked_fill(masked | implausible, -math.inf)
            pairs.append(torch.softmax(z, dim=-1))
        total += torch.stack(pairs).mean(dim=0)  # (V,)
    return (total / len(base)).to(logits.dtype)  # (V,)


def split_paths(advantages: torch.Tensor, n_base: int, tie_margin: float = 0.0) -> tuple[list[int], list[int]]:
    """Rank paths by Δd (descending, ties by index): (base = top n_base, references = rest).

    Paths within `tie_margin` of the best Δd are tied with it: they come first, by index
    (the search orders paths by probability, most probable first)."""
    k_paths = advantages.shape[0]
    if isinstance(n_base, bool) or not isinstance(n_base, numbers.Integral) or not 1 <= n_base <= k_paths:
        raise ValueError(f"n_base must be an integer in 1..K = 1..{k_paths}, got {n_base!r}")
    if not tie_margin >= 0:
        raise ValueError(f"tie_margin must be >= 0, got {tie_margin!r}")
    best = advantages.max().item()
    tied = [k for k in range(k_paths) if advantages[k].item() >= best - tie_margin]
    rest = sorted((k for k in range(k_paths) if k not in tied), key=lambda k: (-advantages[k].item(), k))
    order = tied + rest
    return order[:n_base], order[n_base:]


def js_divergence(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Jensen-Shannon divergence (natural log) of two (V,) distributions; zero-probability
    tokens add nothing (0 log 0 = 0), so masked tokens give no nan."""
    m = 0.5 * (p + q)  # (V,)
    return 0.5 * (_kl(p, m) + _kl(q, m))


def _kl(p: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    # m >= p / 2, so m > 0 wherever p > 0: only the p = 0 terms need guarding.
    terms = torch.where(p > 0, p * (torch.log(p) - torch.log(m)), torch.zeros_like(p))  # (V,)
    return terms.sum()


def _checked_logits(logits: torch.Tensor) -> torch.Tensor:
    if not torch.is_tensor(logits) or logits.ndim != 2 or not logits.is_floating_point():
        raise ValueError("logits must be a (K, V) float tensor")
    f = logits.double()  # (K, V)
    if torch.isnan(f).any() or torch.isposinf(f).any():
        raise ValueError("logits must be finite or -inf (no nan, no +inf)")
    masked = torch.isneginf(f)  # (K, V)
    if (masked != masked[0]).any():
        raise ValueError("every row of logits must have the same -inf mask")
    if masked[0].all():
        raise ValueError("logits mask every token (-inf everywhere)")
    return f


def _checked_advantages(advantages: torch.Tensor | Sequence[float], k_paths: int) -> torch.Tensor:
    adv = torch.as_tensor(advantages, dtype=torch.float64).cpu()  # (K,)
    if adv.shape != (k_paths,):
        raise ValueError(f"advantages must have shape ({k_paths},), got {tuple(adv.shape)}")
    if torch.isnan(adv).any():
        raise ValueError("advantages must not be nan")
    return adv


class AggregatedLogitsProcessor(LogitsProcessor):
    """Replace every row of a group of K contexts with log(aggregate(group)).

    For greedy decoding (num_beams=1) in `generate`: the scores are (B * K, V),
    B groups of K rows laid out group-major (rows b*K .. b*K+K-1 are the contexts
    of group b). `advantages` is (K,) for one group or (B, K). All rows of a group
    get the same scores, so argmax picks one token for all of them (sampling would
    draw per row and split the contexts). It must be the last processor (see the
    module docstring for the order `generate` uses).
    """

    def __init__(self, advantages, n_base: int, sigma: float, alpha1: float, alpha2: float, gamma: float,
                 tie_margin: float = 0.0, plausibility: float = 0.0):
        adv = torch.as_tensor(advantages, dtype=torch.float64)
        if adv.ndim not in (1, 2):
            raise ValueError(f"advantages must be (K,) or (B, K), got shape {tuple(adv.shape)}")
        self.advantages = adv.reshape(-1, adv.shape[-1])  # (B, K)
        split_paths(self.advantages[0], n_base, tie_margin)  # fail at construction, not mid-generate
        self.n_base, self.sigma, self.alpha1, self.alpha2, self.gamma = n_base, sigma, alpha1, alpha2, gamma
        self.tie_margin, self.plausibility = tie_margin, plausibility

    def __call__(self, input_ids: torch.LongTensor, scores: torch.Tensor) -> torch.Tensor:
        n_groups, k_paths = self.advantages.shape
        if scores.shape[0] != n_groups * k_paths:
            raise ValueError(f"expected {n_groups} x {k_paths} rows of scores, got {scores.shape[0]}")
        groups = scores.view(n_groups, k_paths, -1)  # (B, K, V)
        out = torch.empty_like(groups)  # (B, K, V)
        for b in range(n_groups):
            probs = aggregate(
                groups[b], self.advantages[b], self.n_base, self.sigma, self.alpha1, self.alpha2, self.gamma,
                self.tie_margin, self.plausibility,
            )  # (V,)
            out[b] = torch.log(probs)  # (V,) broadcast to the K rows
        return out.view_as(scores)  # (B * K, V)


@torch.no_grad()
def decode_aggregated(
    model,
    input_ids: torch.LongTensor,
    attention_mask: torch.Tensor,
    advantages,
    n_base: int,
    sigma: float,
    alpha1: float,
    alpha2: float,
    gamma: float,
    max_new_tokens: int,
    allowed_tokens_fn: AllowedTokensFn | None = None,
    tie_margin: float = 0.0,
    plausibility: float = 0.0,
    **model_kwargs,
) -> tuple[torch.LongTensor, torch.Tensor]:
    """Greedy aggregated decoding of K left-padded contexts with one `model.generate` call.

    Args:
        model: any HF generative model (causal LM, `LlavaForConditionalGeneration`).
        input_ids, attention_mask: (K, P) left-padded contexts, one per path.
        advantages: (K,) Δd per path; n_base, sigma, alpha1, alpha2, gamma, tie_margin and
            plausibility as in `aggregate`.
        max_new_tokens: most tokens to generate (fewer if the model's EOS is chosen).
        allowed_tokens_fn: optional constraint, the generated tokens so far (t,) -> allowed
            next token ids; it becomes generate's `prefix_allowed_tokens_fn`, whose mask
            is applied before the aggregation.
        model_kwargs: extra inputs for `generate`, e.g. `pixel_values` (K, C, H, W).

    Returns:
        tokens: (T,) the new tokens, the same for all K contexts.
        logprobs: (T,) log of the aggregated probability of each chosen token.
    """
    prompt_len = input_ids.shape[1]
    prefix_fn = None
    if allowed_tokens_fn is not None:
        prefix_fn = lambda _batch_id, ids: list(allowed_tokens_fn(ids[prompt_len:]))  # noqa: E731
    processor = AggregatedLogitsProcessor(advantages, n_base, sigma, alpha1, alpha2, gamma, tie_margin, plausibility)
    out = model.generate(
        input_ids=input_ids,
        attention_mask=attention_mask,
        max_new_tokens=max_new_tokens,
        do_sample=False,
        num_beams=1,
        logits_processor=LogitsProcessorList([processor]),
        prefix_allowed_tokens_fn=prefix_fn,
        return_dict_in_generate=True,
        output_scores=True,
        **model_kwargs,
    )
    tokens = out.sequences[0, prompt_len:]  # (T,)
    scores = torch.stack(out.scores)[:, 0]  # (T, V) log aggregated probs, row 0 of each step
    logprobs = scores.gather(-1, tokens[:, None]).squeeze(-1)  # (T,)
    return tokens, logprobs


def _constrain(f: torch.Tensor, allowed_tokens_fn: AllowedTokensFn | None, generated: torch.Tensor) -> torch.Tensor:
    """Set the scores (K, V) of tokens the constraint forbids after `generated` to -inf."""
    if allowed_tokens_fn is None:
        return f
    keep = torch.zeros(f.shape[-1], dtype=torch.bool)  # (V,)
    keep[list(allowed_tokens_fn(generated))] = True
    return f.masked_fill(~keep, -math.inf)  # (K, V)


@torch.no_grad()
def decode_aggregated_sequential(
    model,
    contexts: Sequence[torch.LongTensor],
    advantages,
    n_base: int,
    sigma: float,
    alpha1: float,
    alpha2: float,
    gamma: float,
    max_new_tokens: int,
    allowed_tokens_fn: AllowedTokensFn | None = None,
    context_kwargs: Sequence[dict] | None = None,
    tie_margin: float = 0.0,
    plausibility: float = 0.0,
) -> tuple[torch.LongTensor, torch.Tensor, torch.Tensor]:
    """Reference for `decode_aggregated`: K separate full forward passes per step.

    No padding, no batching, no KV cache. Runs exactly `max_new_tokens` steps (no
    EOS stop). `contexts` are K 1-D token id tensors; `context_kwargs[k]` holds the
    extra forward inputs of context k, e.g. {"pixel_values": (1, C, H, W)}.

    Returns:
        tokens: (T,) chosen tokens; logprobs: (T,) their log aggregated probability;
        probs: (T, V) the aggregated distribution of every step.
    """
    context_kwargs = context_kwargs or [{} for _ in contexts]
    generated = contexts[0].new_empty(0)  # (t,)
    all_probs = []
    for _ in range(max_new_tokens):
        rows = [
            model(input_ids=torch.cat([c, generated])[None], **kw).logits[0, -1]  # (V,)
            for c, kw in zip(contexts, context_kwargs, strict=True)
        ]
        f = _constrain(torch.stack(rows).float(), allowed_tokens_fn, generated)  # (K, V), float32 as in generate
        probs = aggregate(f, advantages, n_base, sigma, alpha1, alpha2, gamma, tie_margin, plausibility)  # (V,)
        all_probs.append(probs)
        generated = torch.cat([generated, probs.argmax()[None]])  # (t + 1,)
    probs = torch.stack(all_probs)  # (T, V)
    logprobs = torch.log(probs.gather(-1, generated[:, None]).squeeze(-1))  # (T,)
    return generated, logprobs, probs


@torch.no_grad()
def decode_aggregated_unbatched(
    model,
    contexts: Sequence[torch.LongTensor],
    advantages,
    n_base: int,
    sigma: float,
    alpha1: float,
    alpha2: float,
    gamma: float,
    max_new_tokens: int,
    eos_token_id: int,
    allowed_tokens_fn: AllowedTokensFn | None = None,
    context_kwargs: Sequence[dict] | None = None,
    tie_margin: float = 0.0,
    plausibility: float = 0.0,
) -> torch.LongTensor:
    """`decode_aggregated` one context at a time, each with its own KV cache.

    The same tokens as the batched path, computed by K forward passes of batch 1 per
    step: the baseline that the speed benchmark compares batching with (unlike the
    cache-free `decode_aggregated_sequential`, it does no more work than batching).
    """
    context_kwargs = context_kwargs or [{} for _ in contexts]
    caches, logits = [], []
    for ids, kwargs in zip(contexts, context_kwargs, strict=True):
        out = model(input_ids=ids[None], use_cache=True, **kwargs)
        caches.append(out.past_key_values)
        logits.append(out.logits[0, -1])  # (V,)
    generated = contexts[0].new_empty(0)  # (t,)
    for _ in range(max_new_tokens):
        f = _constrain(torch.stack(logits).float(), allowed_tokens_fn, generated)  # (K, V)
        token = aggregate(f, advantages, n_base, sigma, alpha1, alpha2, gamma, tie_margin, plausibility).argmax()  # ()
        generated = torch.cat([generated, token[None]])  # (t + 1,)
        if token.item() == eos_token_id:
            break
        for k, ids in enumerate(contexts):
            length = ids.shape[0] + generated.shape[0]
            out = model(input_ids=token.view(1, 1), past_key_values=caches[k], use_cache=True,
                        position_ids=torch.tensor([[length - 1]]), cache_position=torch.tensor([length - 1]))
            caches[k], logits[k] = out.past_key_values, out.logits[0, -1]
    return generated
