"""Tests of aggregated multi-path decoding (eqs. 3-4) and its batched HF path."""

import math

import numpy as np
import pytest
import torch
from transformers import (
    CLIPVisionConfig,
    LlamaConfig,
    LlamaForCausalLM,
    LlavaConfig,
    LlavaForConditionalGeneration,
    LogitsProcessorList,
)

from vgmr.planner import AggregatedLogitsProcessor, aggregate
from vgmr.planner.decoding import decode_aggregated, decode_aggregated_sequential, js_divergence

# Rows are logs of small integers, so with alpha1 = alpha2 = 1 every softmax below is a
# ratio of integers: exp(f^k + f^j) = x_k x_j and exp(2 f^k - f^m) = x_k^2 / x_m.
X = np.array([[1, 2, 3, 4], [4, 3, 2, 1], [1, 1, 2, 2]], dtype=np.float64)
F = torch.tensor(np.log(X))  # (3, 4)
HAND = {
    "comp01": np.array([4, 6, 6, 4]) / 20,  # x0 x1
    "comp21": np.array([4, 3, 4, 2]) / 13,  # x2 x1
    "comp02": np.array([1, 2, 6, 8]) / 17,  # x0 x2
    "contr01": np.array([3, 16, 54, 192]) / 265,  # x0^2 / x1 = [1/4, 4/3, 9/2, 16]
    "contr21": np.array([3, 4, 24, 48]) / 79,  # x2^2 / x1 = [1/4, 1/3, 2, 4]
    "contr02": np.array([2, 8, 9, 16]) / 35,  # x0^2 / x2 = [1, 4, 9/2, 8]
}


def agg(advantages, n_base, sigma, gamma, logits=F, alpha1=1.0, alpha2=1.0):
    return aggregate(logits, torch.tensor(advantages, dtype=torch.float64), n_base, sigma, alpha1, alpha2, gamma)


def test_promising_branch_is_complementary():
    # ranks 0, 2, 1: base {0, 2}, reference 1 promising (Δd >= σ)
    out = agg([3.0, 0.0, 1.0], n_base=2, sigma=-1.0, gamma=0.0)
    np.testing.assert_allclose(out.numpy(), (HAND["comp01"] + HAND["comp21"]) / 2, atol=1e-12)


def test_suboptimal_low_divergence_is_complementary():
    # JSD <= ln 2 < γ, so the suboptimal reference 1 is used complementarily
    out = agg([3.0, 0.0, 1.0], n_base=2, sigma=10.0, gamma=1.0)
    np.testing.assert_allclose(out.numpy(), (HAND["comp01"] + HAND["comp21"]) / 2, atol=1e-12)


def test_suboptimal_high_divergence_is_contrastive():
    # JSD >= 0 = γ: contrastive (1 + α2) f^k - α2 f^m
    out = agg([3.0, 0.0, 1.0], n_base=2, sigma=10.0, gamma=0.0)
    np.testing.assert_allclose(out.numpy(), (HAND["contr01"] + HAND["contr21"]) / 2, atol=1e-12)


def test_divergence_is_judged_per_pair():
    # JSD(p0, p1) = sum p0 ln(4 p0) (p1 is p0 reversed, their mean is uniform)
    p = X / X.sum(1, keepdims=True)
    jsd01 = float((p[0] * np.log(4 * p[0])).sum())
    jsd21 = float(js_divergence(torch.tensor(p[2]), torch.tensor(p[1])))
    assert jsd21 < jsd01
    gamma = (jsd01 + jsd21) / 2  # pair (0, 1) contrastive, pair (2, 1) complementary
    out = agg([3.0, 0.0, 1.0], n_base=2, sigma=10.0, gamma=gamma)
    np.testing.assert_allclose(out.numpy(), (HAND["contr01"] + HAND["comp21"]) / 2, atol=1e-12)


def test_sigma_boundary_counts_as_promising_and_references_are_averaged():
    # base {0}; reference 1 has Δd = σ (promising), reference 2 is suboptimal, contrastive
    out = agg([3.0, 1.0, 0.0], n_base=1, sigma=1.0, gamma=0.0)
    np.testing.assert_allclose(out.numpy(), (HAND["comp01"] + HAND["contr02"]) / 2, atol=1e-12)


def test_no_references_averages_base_softmax():
    out = agg([0.0, 5.0, 1.0], n_base=3, sigma=0.0, gamma=0.0)
    expected = (X[0] / 10 + X[1] / 10 + X[2] / 6) / 3
    np.testing.assert_allclose(out.numpy(), expected, atol=1e-12)


def test_ties_ranked_by_index():
    # all Δd equal: path 0 is the base, 1 and 2 references (promising: σ = -inf)
    out = agg([1.0, 1.0, 1.0], n_base=1, sigma=-math.inf, gamma=0.0)
    np.testing.assert_allclose(out.numpy(), (HAND["comp01"] + HAND["comp02"]) / 2, atol=1e-12)
    # tie between 1 and 2 at the top, 0 last: base {1}
    out = agg([0.0, 2.0, 2.0], n_base=1, sigma=-math.inf, gamma=0.0, logits=F[[1, 0, 2]])
    np.testing.assert_allclose(out.numpy(), (HAND["comp01"] + HAND["comp02"]) / 2, atol=1e-12)


def test_tie_margin_keeps_the_more_probable_path_among_near_ties():
    # path 2 leads path 0 by 0.4 < margin 0.5: both are tied at the top, path 0 (more probable) is the base
    out = aggregate(F, torch.tensor([2.6, 0.0, 3.0]), 1, 1.0, 1.0, 1.0, 0.0, tie_margin=0.5)
    np.testing.assert_allclose(out.numpy(), (HAND["contr01"] + HAND["comp02"]) / 2, atol=1e-12)
    # without the margin path 2 is the base, as in the paper
    out = aggregate(F, torch.tensor([2.6, 0.0, 3.0]), 1, 1.0, 1.0, 1.0, 0.0)
    np.testing.assert_allclose(out.numpy(), (HAND["contr21"] + HAND["comp02"]) / 2, atol=1e-12)  # x2 x0 = x0 x2


def test_plausibility_bound_masks_tokens_the_base_path_finds_implausible():
    # base 0 (p0 = [.1, .2, .3, .4]), reference 1 contrastive; β = 0.6 keeps tokens with p0 >= 0.24
    out = aggregate(F[:2], torch.tensor([3.0, 0.0]), 1, 10.0, 1.0, 1.0, 0.0, plausibility=0.6)
    expected = np.array([0, 0, 54, 192]) / 246  # contr01 on tokens 2 and 3 only
    np.testing.assert_allclose(out.numpy(), expected, atol=1e-12)


@pytest.mark.parametrize("n_base", [0, 4, -1, 1.5])
def test_n_base_out_of_range(n_base):
    with pytest.raises(ValueError, match=r"1\.\.3"):
        agg([0.0, 1.0, 2.0], n_base=n_base, sigma=0.0, gamma=0.0)
    with pytest.raises(ValueError, match=r"1\.\.3"):
        AggregatedLogitsProcessor([0.0, 1.0, 2.0], n_base, 0.0, 1.0, 1.0, 0.1)


def test_bad_logits_rejected():
    one_row_masked = F.clone()
    one_row_masked[0, 1] = -math.inf
    with pytest.raises(ValueError, match="same -inf mask"):
        agg([0.0, 1.0, 2.0], 1, 0.0, 0.0, logits=one_row_masked)
    with pytest.raises(ValueError, match="nan"):
        agg([0.0, 1.0, 2.0], 1, 0.0, 0.0, logits=torch.full((3, 4), math.nan))


@pytest.mark.parametrize("alpha1, alpha2", [(1.0, 1.0), (0.0, 0.0), (-0.5, 2.0)])
def test_masked_tokens_stay_zero_without_nan(alpha1, alpha2):
    logits = F.clone()
    logits[:, [1, 3]] = -math.inf  # shared constraint mask
    for gamma in (0.0, 1.0):  # contrastive and complementary suboptimal references
        out = agg([2.0, 1.0, 0.0], n_base=1, sigma=0.5, gamma=gamma, logits=logits, alpha1=alpha1, alpha2=alpha2)
        assert not torch.isnan(out).any()
        assert out[1] == 0 and out[3] == 0
        assert math.isclose(float(out.sum()), 1.0, abs_tol=1e-12)
    assert not torch.isnan(js_divergence(torch.softmax(logits[0], -1), torch.softmax(logits[1], -1)))


def test_output_dtype_follows_logits():
    out = agg([0.0, 1.0, 2.0], 1, 0.5, 0.1, logits=F.float())
    assert out.dtype == torch.float32 and out.shape == (4,)


# --- independent re-implementation: plain loops over numpy arrays -----------------


def reference_aggregate(f, adv, n_base, sigma, a1, a2, gamma):
    k_paths, vocab = f.shape
    allowed = [v for v in range(vocab) if f[0, v] != -np.inf]

    def softmax(z):
        out = np.zeros(vocab)
        top = max(z[v] for v in allowed)
        total = sum(math.exp(z[v] - top) for v in allowed)
        for v in allowed:
            out[v] = math.exp(z[v] - top) / total
        return out

    def jsd(p, q):
        d = 0.0
        for v in allowed:
            m = (p[v] + q[v]) / 2
            if p[v] > 0:
                d += 0.5 * p[v] * math.log(p[v] / m)
            if q[v] > 0:
                d += 0.5 * q[v] * math.log(q[v] / m)
        return d

    order = sorted(range(k_paths), key=lambda k: (-adv[k], k))
    base, refs = order[:n_base], order[n_base:]
    result = np.zeros(vocab)
    for k in base:
        inner = np.zeros(vocab)
        for r in refs:
            comp = np.array([f[k, v] + a1 * f[r, v] if v in allowed else -np.inf for v in range(vocab)])
            contr = np.array([(1 + a2) * f[k, v] - a2 * f[r, v] if v in allowed else -np.inf for v in range(vocab)])
            use_comp = adv[r] >= sigma or jsd(softmax(f[k]), softmax(f[r])) < gamma
            inner += softmax(comp if use_comp else contr)
        result += inner / len(refs) if refs else softmax(f[k])
    return result / len(base)


def test_matches_independent_implementation_on_random_inputs():
    rng = np.random.default_rng(0)
    branches = set()
    for _ in range(300):
        k_paths, vocab = int(rng.integers(1, 7)), int(rng.integers(2, 12))
        f = rng.normal(0, 2, (k_paths, vocab))
        if rng.random() < 0.3:  # a shared constraint mask, one token left at least
            f[:, rng.permutation(vocab)[: int(rng.integers(1, vocab))]] = -np.inf
        adv = rng.integers(-2, 3, k_paths).astype(np.float64)  # small ints: ties and Δd = σ happen
        n_base, sigma = int(rng.integers(1, k_paths + 1)), float(rng.integers(-2, 3))
        a1, a2, gamma = rng.uniform(0, 2), rng.uniform(0, 2), rng.uniform(0, 0.3)
        got = aggregate(torch.tensor(f), torch.tensor(adv), n_base, sigma, a1, a2, gamma).numpy()
        np.testing.assert_allclose(got, reference_aggregate(f, adv, n_base, sigma, a1, a2, gamma), atol=1e-10)
        assert (got >= 0).all() and math.isclose(got.sum(), 1.0, abs_tol=1e-10)
        branches.add((n_base == k_paths, bool((adv >= sigma).any()), gamma > 0.1))
    assert len(branches) >= 6  # the draws exercised varied set splits and thresholds


# --- batched generate versus K separate forward passes ------------------------------

PAD = 0
SETTINGS = dict(n_base=1, sigma=0.0, alpha1=0.7, alpha2=0.5, gamma=0.21)
# base {0}; promising 3; suboptimal 1 and 2, whose first-step JSDs to path 0 (0.19, 0.23)
# straddle γ, so all three branches of eqs. 3-4 are used
ADVANTAGES = [2.0, -0.5, -1.0, 1.0]


@pytest.fixture(scope="module")
def tiny_llama():
    torch.manual_seed(0)
    config = LlamaConfig(
        vocab_size=48, hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=4,
        num_key_value_heads=2, max_position_embeddings=64, bos_token_id=1, eos_token_id=None, pad_token_id=PAD,
        initializer_range=0.2,  # peaked, distinct next-token distributions per context
    )
    return LlamaForCausalLM(config).eval()


def left_pad(contexts):
    width = max(len(c) for c in contexts)
    ids = torch.full((len(contexts), width), PAD, dtype=torch.long)  # (K, P)
    mask = torch.zeros_like(ids)  # (K, P)
    for k, c in enumerate(contexts):
        ids[k, width - len(c):], mask[k, width - len(c):] = c, 1
    return ids, mask


def contexts_for_test():
    gen = torch.Generator().manual_seed(1)
    return [torch.randint(3, 48, (n,), generator=gen) for n in (5, 9, 3, 7)]


def allowed(generated):
    # depends only on the shared generated prefix, so every row has the same mask
    return list(range(3 + len(generated), 3 + len(generated) + 12))


@pytest.mark.parametrize("allowed_tokens_fn", [None, allowed])
def test_batched_equals_sequential(tiny_llama, allowed_tokens_fn):
    contexts = contexts_for_test()
    ids, mask = left_pad(contexts)
    tokens, logprobs = decode_aggregated(
        tiny_llama, ids, mask, ADVANTAGES, max_new_tokens=6, allowed_tokens_fn=allowed_tokens_fn, **SETTINGS
    )
    ref_tokens, ref_logprobs, ref_probs = decode_aggregated_sequential(
        tiny_llama, contexts, ADVANTAGES, max_new_tokens=6, allowed_tokens_fn=allowed_tokens_fn, **SETTINGS
    )
    assert tokens.tolist() == ref_tokens.tolist()
    torch.testing.assert_close(logprobs, ref_logprobs, atol=1e-5, rtol=0)
    if allowed_tokens_fn is not None:
        for t, probs in enumerate(ref_probs):  # (V,) masked tokens have zero probability
            outside = torch.ones_like(probs, dtype=torch.bool)
            outside[allowed(tokens[:t])] = False
            assert (probs[outside] == 0).all()


def test_all_rows_share_tokens_and_distributions(tiny_llama):
    contexts = contexts_for_test()
    ids, mask = left_pad(contexts)
    processor = AggregatedLogitsProcessor(ADVANTAGES, **SETTINGS)
    out = tiny_llama.generate(
        input_ids=ids, attention_mask=mask, max_new_tokens=6, do_sample=False, num_beams=1,
        logits_processor=LogitsProcessorList([processor]), return_dict_in_generate=True, output_scores=True,
    )
    new = out.sequences[:, ids.shape[1]:]  # (K, T)
    assert (new == new[0]).all()
    _, _, ref_probs = decode_aggregated_sequential(tiny_llama, contexts, ADVANTAGES, max_new_tokens=6, **SETTINGS)
    for t, scores in enumerate(out.scores):  # (K, V) log aggregated probabilities
        probs = scores.exp()  # (K, V)
        assert (probs == probs[0]).all()
        torch.testing.assert_close(probs[0], ref_probs[t], atol=1e-5, rtol=0)


def test_llava_batched_equals_sequential():
    torch.manual_seed(0)
    vision = CLIPVisionConfig(
        hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2, image_size=16, patch_size=8
    )
    text = LlamaConfig(
        vocab_size=40, hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=4,
        num_key_value_heads=2, bos_token_id=1, eos_token_id=None, pad_token_id=PAD, initializer_range=0.2,
    )
    image_token = 39
    model = LlavaForConditionalGeneration(
        LlavaConfig(vision_config=vision, text_config=text, image_token_id=image_token, vision_feature_layer=-1)
    ).eval()
    gen = torch.Generator().manual_seed(3)
    image = torch.full((4,), image_token)  # (16 / 8)^2 patch tokens
    contexts = [torch.cat([torch.randint(3, 39, (n,), generator=gen), image, torch.tensor([5, 6])]) for n in (1, 4, 2)]
    pixel_values = torch.randn(3, 3, 16, 16, generator=gen)  # (K, C, H, W)
    ids, mask = left_pad(contexts)
    advantages, settings = [0.0, 2.0, 1.0], dict(SETTINGS, n_base=2)
    tokens, logprobs = decode_aggregated(
        model, ids, mask, advantages, max_new_tokens=4, pixel_values=pixel_values, **settings
    )
    ref_tokens, ref_logprobs, _ = decode_aggregated_sequential(
        model, contexts, advantages, max_new_tokens=4,
        context_kwargs=[{"pixel_values": pixel_values[k: k + 1]} for k in range(3)], **settings,
    )
    assert tokens.tolist() == ref_tokens.tolist()
    torch.testing.assert_close(logprobs, ref_logprobs, atol=1e-5, rtol=0)


def test_processor_handles_groups_of_contexts():
    gen = torch.Generator().manual_seed(2)
    scores = torch.randn(2 * 3, 5, generator=gen)  # (B * K, V) group-major
    advantages = torch.tensor([[0.0, 2.0, 1.0], [1.0, 1.0, -1.0]])  # (B, K)
    out = AggregatedLogitsProcessor(advantages, 1, 0.5, 1.0, 1.0, 0.05)(None, scores)  # (B * K, V)
    for b in range(2):
        expected = aggregate(scores[3 * b: 3 * b + 3], advantages[b], 1, 0.5, 1.0, 1.0, 0.05).log()  # (V,)
        torch.testing.assert_close(out[3 * b: 3 * b + 3], expected.expand(3, -1))
    with pytest.raises(ValueError, match="rows"):
        AggregatedLogitsProcessor(advantages, 1, 0.5, 1.0, 1.0, 0.05)(None, scores[:4])
