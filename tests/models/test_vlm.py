import dataclasses

import numpy as np
import pytest
import torch
from transformers import (
    CLIPImageProcessorPil,
    CLIPVisionConfig,
    LlamaConfig,
    LlavaConfig,
    LlavaForConditionalGeneration,
)

from vgmr.env import Expert, State, Task
from vgmr.env.actions import COLORS, parse_action
from vgmr.models import Context, VLMPolicy, describe_scene, render_prompt, verbalize_feedback
from vgmr.models.tokenizer import build_tokenizer


@pytest.fixture(scope="module")
def policy():
    from vgmr.config import load_config

    return VLMPolicy(load_config("smoke").vlm, seed=0)


@pytest.fixture
def contexts(cfg, images):
    """Four contexts of different kinds, colour sets and history lengths."""
    size = cfg.vlm.image_size

    def make(index: int, **extra) -> Context:
        goal, image = images(2, size)
        colors = list(COLORS[index : index + 2 + index])
        return Context(goal, image, history=["pick up red"] * index, colors=colors, **extra)

    return [
        make(0),
        make(1, plan=["pick up orange", "insert orange"], delta_d=2.0),
        make(2, plan=["pick up green"], future_image=images(1, size)[0]),
        make(3),
    ]


def test_verbalized_feedback():
    assert verbalize_feedback(2.0) == "the plan moves the board 2 steps closer to the goal"
    assert verbalize_feedback(-1.2) == "the plan moves the board 1 step farther from the goal"
    assert verbalize_feedback(0.4) == "the plan does not change the distance to the goal"
    assert verbalize_feedback(99) == verbalize_feedback(20)


def test_templates_follow_the_context_fields(contexts):
    assert [c.kind for c in contexts] == ["propose", "reflect", "reflect_future", "propose"]
    assert [len(c.images()) for c in contexts] == [2, 2, 3, 2]
    reflect = render_prompt(contexts[1], history_len=4)
    assert "plan : pick up orange , insert orange" in reflect and "2 steps closer" in reflect
    assert "future image" in render_prompt(contexts[2], history_len=4)
    with pytest.raises(ValueError, match="exactly one"):
        Context(contexts[0].goal_image, contexts[0].image, plan=["done"]).kind


def test_every_prompt_word_is_in_the_vocabulary(contexts):
    tokenizer = build_tokenizer()
    for context in contexts:
        ids = tokenizer(render_prompt(context, history_len=4) + " reorient white done").input_ids
        assert tokenizer.unk_token_id not in ids


def test_describe_names_off_board_held_and_blocking_pieces_in_goal_order(contexts):
    beam = {"kind": "beam", "pose": {"x": 0, "y": 0, "axis": "x", "length": 0.2}}
    task = Task.from_dict({
        "pieces": [{"color": c, **beam, "pose": {**beam["pose"], "z": z}}
                   for c, z in (("red", 0.03), ("blue", 0.0), ("green", 0.015))],
        "dependencies": [["blue", "green"], ["green", "red"]],
        "initial": {"red": "inserted", "blue": "upright", "green": "lying"},
    })
    state = State.initial(task)
    assert describe_scene(Expert(task), state) == (
        "off board : blue , green . in hand : none . blocking : red . bottom to top : blue , green , red")
    held = state.replace("green", "lying", held="green")
    assert "in hand : green" in describe_scene(Expert(task), held)
    describe = Context(contexts[0].goal_image, contexts[0].image, colors=list(task.colors), describe=True)
    assert describe.kind == "describe" and len(describe.images()) == 2
    text = render_prompt(describe, history_len=4) + " " + describe_scene(Expert(task), state)
    assert build_tokenizer().unk_token_id not in build_tokenizer()(text).input_ids
    with pytest.raises(ValueError, match="describe"):
        Context(contexts[0].goal_image, contexts[0].image, plan=["done"], delta_d=1.0, describe=True).kind


def test_build_inputs_shapes_and_labels(policy, contexts):
    batch = policy.build_inputs(contexts, answers=["pick up red", "insert orange", "done", "reorient blue"])
    rows, width = batch["input_ids"].shape
    assert rows == 4 and batch["labels"].shape == (4, width)
    assert batch["pixel_values"].shape == (9, 3, 64, 64)  # 2 + 2 + 3 + 2 images
    image_tokens = (batch["input_ids"] == policy.model.config.image_token_id).sum(1)
    assert image_tokens.tolist() == [2 * 16, 2 * 16, 3 * 16, 2 * 16]  # (64 / 16)^2 patches each
    answer_lengths = (batch["labels"] != -100).sum(1).tolist()
    assert answer_lengths == [4, 3, 2, 3]  # words + end token
    assert (batch["input_ids"][:, -1] == policy.tokenizer.eos_token_id).all()  # left padded
    assert policy.loss(batch).ndim == 0


def test_constrained_proposals_are_well_formed(policy, contexts, cfg):
    proposals = policy.propose(contexts)
    for context, proposal in zip(contexts, proposals):
        assert len(proposal.actions) == cfg.vlm.num_candidates == len(set(proposal.actions))
        for action in proposal.actions:
            parse_action(action, context.colors)  # raises unless well-formed over the task's colours
        assert proposal.log_probs == sorted(proposal.log_probs, reverse=True)
        assert all(lp < 0 for lp in proposal.log_probs)


def test_batched_proposals_equal_single_ones(policy, contexts):
    batched = policy.propose(contexts)
    for context, proposal in zip(contexts, batched):
        single = policy.propose([context])[0]
        assert single.actions == proposal.actions
        np.testing.assert_allclose(single.log_probs, proposal.log_probs, atol=1e-4)


def test_log_probs_equal_teacher_forced_sums(policy, contexts):
    proposals = policy.propose(contexts)
    top = [proposal.actions[0] for proposal in proposals]
    batch = policy.build_inputs(contexts, top)
    with torch.no_grad():
        log_probs = policy._forward(batch).logits.log_softmax(-1)[:, :-1]  # (B, T-1, V)
    labels = batch["labels"][:, 1:]
    picked = log_probs.gather(-1, labels.clamp(min=0).unsqueeze(-1)).squeeze(-1) * (labels != -100)
    np.testing.assert_allclose(picked.sum(1).numpy(), [p.log_probs[0] for p in proposals], atol=1e-4)


def test_hidden_state_and_next_token_logits(policy, contexts, cfg):
    hidden = policy.hidden_state(contexts)
    assert hidden.shape == (4, cfg.vlm.text_width) == (4, cfg.trigger.in_features)
    torch.testing.assert_close(policy.hidden_state(contexts[1:2]), hidden[1:2], atol=1e-4, rtol=1e-4)
    logits = policy.next_token_logits(contexts, [[], policy.answer_ids("insert orange")[:1], [], []])
    assert logits.shape == (4, len(policy.tokenizer))
    allowed = policy.allowed_next_tokens(contexts[1].colors, policy.answer_ids("insert orange")[:1])
    in_vocabulary_order = sorted(contexts[1].colors, key=policy.tokenizer.convert_tokens_to_ids)
    assert policy.tokenizer.convert_ids_to_tokens(allowed) == in_vocabulary_order


def test_overfits_one_batch_and_then_proposes_the_answers(cfg, contexts):
    policy = VLMPolicy(cfg.vlm, seed=1)
    answers = ["pick up red", "insert orange", "put down yellow", "done"]
    batch = policy.build_inputs(contexts, answers)
    optimizer = torch.optim.AdamW(policy.model.parameters(), lr=3e-3)
    policy.model.train()
    losses = []
    for _ in range(40):
        loss = policy.loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    policy.model.eval()
    assert losses[-1] < losses[0] / 10
    assert [proposal.actions[0] for proposal in policy.propose(contexts)] == answers


def test_save_load_round_trip(policy, contexts, tmp_path):
    policy.save_pretrained(tmp_path / "vlm")
    loaded = VLMPolicy.from_pretrained(tmp_path / "vlm")
    assert loaded.config == dataclasses.replace(policy.config, pretrained_dir=str(tmp_path / "vlm"))
    assert loaded.propose(contexts) == policy.propose(contexts)
    torch.testing.assert_close(loaded.hidden_state(contexts), policy.hidden_state(contexts), atol=0, rtol=0)


def test_missing_and_corrupt_checkpoints_name_the_path(policy, tmp_path, corrupt):
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "absent")):
        VLMPolicy.from_pretrained(tmp_path / "absent")
    policy.save_pretrained(tmp_path / "vlm")
    corrupt(tmp_path / "vlm" / "model.safetensors")
    with pytest.raises(ValueError, match=str(tmp_path / "vlm")):
        VLMPolicy.from_pretrained(tmp_path / "vlm")
    (tmp_path / "vlm" / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "vlm")):
        VLMPolicy.from_pretrained(tmp_path / "vlm")


def _save_plain_llava(path) -> None:
    """A tiny checkpoint in the layout of llava-hf/llava-1.5: HF model, tokenizer, a resizing
    CLIP image processor, penultimate-layer features; no vgmr config."""
    tokenizer = build_tokenizer()
    config = LlavaConfig(
        vision_config=CLIPVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                                       num_attention_heads=2, image_size=32, patch_size=8),
        text_config=LlamaConfig(vocab_size=len(tokenizer), hidden_size=32, intermediate_size=64,
                                num_hidden_layers=1, num_attention_heads=2, num_key_value_heads=2),
        image_token_index=tokenizer.convert_tokens_to_ids("<image>"), image_seq_length=16,
        vision_feature_layer=-2, vision_feature_select_strategy="default",
    )
    torch.manual_seed(0)
    LlavaForConditionalGeneration(config).save_pretrained(path)
    tokenizer.save_pretrained(path)
    CLIPImageProcessorPil(size={"height": 32, "width": 32}, do_center_crop=False).save_pretrained(path)


def test_loads_a_plain_llava_directory(cfg, contexts, tmp_path):
    _save_plain_llava(tmp_path / "llava")
    config = dataclasses.replace(cfg.vlm, prompt_format="USER: {prompt} ASSISTANT:")
    policy = VLMPolicy.from_pretrained(tmp_path / "llava", config=config)
    assert policy.num_image_tokens == 16  # 64 px env images resized to the tower's 32 px
    for context, proposal in zip(contexts, policy.propose(contexts)):
        assert all(parse_action(action, context.colors) for action in proposal.actions)
    assert policy.hidden_state(contexts[:2]).shape == (2, 32)


def test_clear_errors_for_wrong_inputs(policy, contexts, images):
    wrong_size = Context(*images(2, 32), colors=["red"])
    with pytest.raises(ValueError, match="vlm.image_size"):
        policy.build_inputs([wrong_size])
    with pytest.raises(ValueError, match="colours"):
        policy.propose([dataclasses.replace(contexts[0], colors=[])])
