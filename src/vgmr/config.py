"""Configuration: one dataclass per component, scale presets, and `load_config`.

`load_config(scale, **overrides)` returns a `Config` with the preset of `scale`
applied over the defaults and then `overrides`, given as `section__field=value`
(keyword-friendly) or as ``**{"section.field": value}``. Every field is documented
where it is declared, cleanrl-style; an unknown scale, section or field is a
`ValueError` that lists what is allowed. Every value is converted to its field's type
(`vgmr.typed`: "False" is false, "1.5" is no integer) and checked against its bound
(`vgmr.config_checks`), the training sections included.

This module imports nothing heavy, so that notebooks and the command line can
resolve a configuration before torch loads.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, ClassVar

from vgmr.config_checks import TRAIN_SECTIONS, field_types, validate
from vgmr.typed import typed


@dataclass
class EnvConfig:
    """The board-assembly environment (`vgmr.env.AssemblyEnv`)."""

    level: str = "hard"
    """task difficulty: "medium" (2-4 pieces) or "hard" (5-8 pieces)"""
    image_size: int = 96
    """side of the square RGB observations in pixels (at most 128)"""
    failure_rate: float = 0.0
    """probability epsilon that a valid action fails (a failed insert drops the piece lying)"""
    max_steps: int = 50
    """episode length after which the env truncates (the paper evaluates 50 steps)"""


@dataclass
class VLMConfig:
    """The VLM policy (`vgmr.models.VLMPolicy`): a LLaVA built from this config, or loaded."""

    pretrained_dir: str = ""
    """local LLaVA checkpoint directory to load (paper: LLaVA-1.5-13B); empty builds the tiny model below"""
    image_size: int = 96
    """side of the images the vision tower sees, in pixels; derived from env.image_size"""
    patch_size: int = 16
    """side of a vision patch in pixels; (image_size / patch_size)^2 image tokens per image"""
    vision_layers: int = 2
    """transformer layers of the CLIP vision tower"""
    vision_width: int = 128
    """hidden size of the vision tower (MLP 4x wider)"""
    vision_heads: int = 4
    """attention heads of the vision tower"""
    text_layers: int = 4
    """decoder layers of the Llama language model"""
    text_width: int = 192
    """hidden size of the language model (MLP 4x wider); the trigger reads states of this size"""
    text_heads: int = 4
    """attention heads of the language model"""
    history_len: int = 4
    """most recent executed actions written into each prompt"""
    num_candidates: int = 4
    """W: candidate actions `propose` returns (beam width of the constrained beam search)"""
    prompt_format: str = "{prompt}"
    """chat wrapper around the prompt; LLaVA-1.5 checkpoints expect "USER: {prompt} ASSISTANT:" """
    dtype: str = "float32"
    """parameter dtype: float32, bfloat16 or float16 (half precision for GPUs)"""

    INFERENCE_FIELDS: ClassVar[tuple[str, ...]] = ("num_candidates",)


@dataclass
class CriticConfig:
    """The critic (`vgmr.models.Critic`): ResNet on (current, imagined future, goal) -> Δd."""

    image_size: int = 96
    """side of the input images in pixels; derived from env.image_size"""
    depths: list[int] = field(default_factory=lambda: [3, 4, 6, 3])
    """basic blocks per stage; 3-4-6-3 is the ResNet-34 layout of the paper"""
    hidden_sizes: list[int] = field(default_factory=lambda: [16, 32, 64, 128])
    """channels of the four stages (ResNet-34 proper: 64-128-256-512)"""
    embedding_size: int = 16
    """channels of the stem convolution (ResNet-34 proper: 64)"""
    plan_embedding_size: int = 16
    """size of the learned embedding of the plan's actions that the head reads beside the images; 0 reads the images
    alone, as the paper's critic does. The plan tells the critic what was done when the imagined future is blurred"""
    reads_future: bool = True
    """False: the current image stands in for the future one, so the critic values the plan from where it starts
    (a Q-value) and an imagined future cannot mislead it; the paper's critic reads the imagined future"""


@dataclass
class TriggerConfig:
    """The early-exit trigger (`vgmr.models.Trigger`): MLP on the VLM's last hidden state."""

    in_features: int = 192
    """size of the VLM hidden state it reads (equal to vlm.text_width; 5120 for LLaVA-1.5-13B)"""
    inputs: str = "hidden+confidence"
    """what the MLP reads: "hidden" (the VLM's last hidden state at the proposal's last token, the paper),
    "confidence" (the proposal's own sequence log-probability, its margin over the second candidate and the
    entropy of the W candidates' probabilities) or "hidden+confidence" (both, side by side). On the post-trained
    policy's held-out closed-loop states (2026-12-18) the MLP's AUROC was 0.82-0.84 on the hidden state alone and
    0.87-0.90 on both, over three seeds (results/default/probes/README.md)"""
    label: str = "optimal"
    """what the trigger learns to predict of the proposal: "optimal" (one step closer to the goal, as the simulator
    relabels it) or "expert" (equal to the expert's action, the paper's label, which calls a right proposal wrong
    wherever several actions are optimal)"""
    early_stop: str = "loss"
    """what picks the best epoch on the validation split, and stops training after train_trigger.patience epochs
    without a better one: "accuracy" (the paper; metrics.csv's val_loss then holds the error at p = 0.5) or "loss"
    (eq. 6's BCE). On accuracy, which moves by steps, the default trigger stopped after 15-17 epochs at AUROC 0.66
    on the hidden state, against 74 epochs and 0.82 on the loss"""
    hidden_size: int = 64
    """hidden units of the two-layer MLP (the paper: 64)"""
    positive_weight: float = 1.0
    """w*alpha_3 of eq. 6: weight of the positive (proposal = expert) term of the BCE; < 1 down-weights the
    majority class"""
    threshold: float = 0.3
    """confidence at or above which the planner exits early with the proposal. The rule that chooses it
    (`vgmr.evaluation.threshold.choose_threshold`, from episode files of ours at several thresholds on
    seeds/tuning.txt): the lowest reflect rate whose success is within 3 points of ours_always_reflect's on the
    same tasks. `default`'s 0.3: of 0.3, 0.5 and 0.65 with the paper's planner on 30 tuning tasks (7, 7 and 6 of
    30 solved, reflecting on every step 7), the lowest reflect rate, 0.32 (results/paper_planner/default/tuning/)"""

    INFERENCE_FIELDS: ClassVar[tuple[str, ...]] = ("threshold",)


@dataclass
class ValidityConfig:
    """The validity model (`vgmr.models.ValidityModel`): ResNet on (current, goal) -> whether the env accepts
    each action; imagined futures keep the image unchanged where it says the env refuses the action."""

    image_size: int = 96
    """side of the input images in pixels; derived from env.image_size"""
    depths: list[int] = field(default_factory=lambda: [2, 2, 2, 2])
    """basic blocks per stage (the ResNet-18 layout)"""
    hidden_sizes: list[int] = field(default_factory=lambda: [16, 32, 64, 128])
    """channels of the four stages"""
    embedding_size: int = 16
    """channels of the stem convolution"""
    threshold: float = 0.8
    """probability of "accepted" below which an imagined future keeps the current image; at `default`, the threshold
    of the highest balanced accuracy on the planner's first actions at tuning tasks' closed-loop states
    (experiments/validity_gate/run.py, results/default/probes/validity_gate/)"""
    insert_threshold: float = 0.0
    """for an insertion, the probability of "accepted" read by the gate_perception stage's head (the piece in the
    hand upright, the goal's order allowing it: `vgmr.models.perception`) below which the gate keeps the current
    image, in place of the validity model, which does not read the order; 0: the validity model decides insertions
    too"""
    order_pick_ups: bool = False
    """with `insert_threshold` > 0, the perception head decides `pick up` as well, at the same threshold: an inserted
    piece comes out only when no piece that must go in after it is in, an order the validity model does not read
    either (most refused first actions it lets through are such pick-ups: experiments/gate_verdicts/run.py,
    results/default/probes/README.md); off: the validity model decides pick-ups"""

    INFERENCE_FIELDS: ClassVar[tuple[str, ...]] = ("threshold", "insert_threshold", "order_pick_ups")


@dataclass
class DynamicsConfig:
    """The diffusion dynamics (`vgmr.models.DiffusionDynamics`, or InstructPix2Pix at paper scale)."""

    pretrained_dir: str = ""
    """local InstructPix2Pix pipeline directory (paper scale); empty builds the pixel-space UNet below"""
    image_size: int = 96
    """side of the images it imagines, in pixels; derived from env.image_size"""
    block_out_channels: list[int] = field(default_factory=lambda: [16, 32, 64])
    """UNet channels per resolution level (each level halves the resolution)"""
    layers_per_block: int = 1
    """ResNet layers per UNet block"""
    num_train_timesteps: int = 1000
    """diffusion steps of the DDPM training noise schedule"""
    num_inference_steps: int = 1
    """DDIM denoising steps per imagined image (default: the change model images as well in 1 step as in 5, at a
    third of the time, docs/changelog.md)"""
    prediction_type: str = "change"
    """what the UNet predicts: change (the next image minus the current one, so that an untrained model copies
    the current image), sample (the next image), epsilon (the DDPM noise) or v_prediction. An epsilon model of
    the default size ignored its conditioning image above t = 300 and imagined noise (docs/changelog.md)"""
    cond_dropout: float = 0.1
    """probability that training replaces the action by the null action (enables guidance)"""
    changed_weight: float = 1.0
    """weight in the training loss of the pixels the action changes, against 1 for the others (the loss is
    normalised by the mean weight). They are about 3 % of a frame, and three steps ahead the UNet draws 22 % of
    the pieces a plan moves where it puts them (results/default/probes/)"""
    guidance_scale: float = 1.0
    """classifier-free guidance on the action; 1 turns it off (one UNet pass per step instead of two)"""
    image_guidance_scale: float = 1.5
    """InstructPix2Pix only: guidance on the current image"""
    gate_refusals: bool = False
    """imagine the current image unchanged where the validity model says the env refuses the action, as the env
    shows it (the paper's planner runs with it: results/paper_planner/); False: the UNet imagines every action, as
    the paper's dynamics do. Off by default: with the episode memory a refused action is seen unchanged after one
    try, and the gate's false refusals cost (10 of 30 tuning tasks solved without it, 5 with it:
    results/default/tuning/2026-12-18_gate-memory/)"""
    dtype: str = "float32"
    """dtype the UNet samples in: float32 (the same images on every CPU, and faster than bfloat16 on CPUs without
    bfloat16 hardware), bfloat16 (1.5-2.3x faster on CPUs with AVX-512 BF16 / AMX, docs/measurements.md) or
    float16 (GPUs); the pipeline trains float32 weights whatever this says"""

    INFERENCE_FIELDS: ClassVar[tuple[str, ...]] = (
        "num_inference_steps", "guidance_scale", "image_guidance_scale", "gate_refusals", "dtype")


@dataclass
class DataConfig:
    """Expert demonstrations and post-training rollouts (`vgmr.data`), on the train seeds."""

    n_train_tasks: int = 400
    """tasks with expert demonstrations: the first ones of seeds/train.txt (paper: 1,000)"""
    n_configs: int = 5
    """initial configurations per demonstration task, 0 .. n_configs-1 (paper: 5)"""
    n_perception_tasks: int = 1800
    """boards (configuration 0 each) whose expert episodes train the vision tower: the first train seeds
    outside the tuning and held-out ones; more boards than the demos, so that reading the stacking
    order generalises to boards never seen (unused when a pre-trained LLaVA is loaded)"""
    n_trigger_tasks: int = 200
    """boards (configuration 0 each) whose closed-loop episodes of the post-trained policy, its top proposal
    executed, train the trigger: the train seeds outside the tuning and held-out ones that follow the first
    max(n_train_tasks, n_rollout_tasks), on which the policy was trained, so that the states are those it meets
    on boards it never saw"""
    n_validity_tasks: int = 500
    """boards whose noisy expert episodes (validity_noise_rate) train the validity model, with each state's
    held-piece variant (`vgmr.data.validity`): the first train seeds outside the tuning and held-out ones"""
    n_gate_boards: int = 10000
    """boards beyond seeds/ (task seeds from 2000 up, skipping any listed there), one state each, the initial one of
    configuration 0, on which the gate's perception head (the `gate_perception` stage) is trained further: each
    brings a goal image the vision stage never saw, and the goal's order is what the head must read
    (experiments/gate_perception/run.py: 77 % of held-out boards' dependency pairs after the vision stage, 84 %
    after 10,000 more boards); 0: the vision stage's boards alone (76 %)"""
    n_validity_configs: int = 2
    """initial configurations per validity board, 0 .. n_validity_configs-1; the configurations of a board share
    its goal image and its dependencies, which are what the model must learn to read"""
    validity_noise_rate: float = 0.5
    """per step of those episodes, probability of a non-expert action: they wander off the expert's path, into the
    states (a blocked piece in the hand, a successor in the way) where the env refuses what a policy proposes"""
    demo_failure_rate: float = 0.0
    """epsilon while the expert demonstrates; 0 keeps the demonstrations clean"""
    demo_noise_rate: float = 0.25
    """per demo step, probability of executing a non-expert action instead (DART); every row keeps the expert's
    label (paper: 0)"""
    demo_retry_rate: float = 0.25
    """per demo step, probability that the demonstrator, holding a piece the expert would not insert now, tries to
    insert it (the cloned policy's commonest closed-loop mistake); rows keep the expert's label (paper: 0)"""
    branch_rate: float = 0.25
    """per demo step, probability of one extra non-executed transition (a non-expert or invalid action) for the
    dynamics data"""
    branch_failure_rate: float = 0.1
    """probability that a valid branch action fails, so the dynamics data shows failures"""
    history_len: int = 8
    """executed actions stored with each row (at least vlm.history_len, which the prompt shows)"""
    horizon: int = 3
    """H: steps of the executed plan a_{t:t+H-1} and of Δd^(H) = d(s_t) - d(s_{t+H}) (paper: 5); equal to
    planner.horizon"""
    p_learner: float = 0.5
    """p of Algorithm 1: probability of executing the learner's action rather than the expert's (not given in
    the paper)"""
    describe_rate: float = 0.5
    """share of the rows of describe_source that also train the VLM to describe its images (off-board pieces, piece in
    hand, goal order); 0: none"""
    describe_source: str = "perception"
    """whose rows the describe examples are made from: "demos", or "perception" (the vision stage's boards: more
    goal images than the demos' n_train_tasks, so that reading the goal's order is learnt from more boards)"""
    replay_rate: float = 0.25
    """share of the pre-training examples D (demonstrations and their describe examples, a seeded subset) that
    post-training replays beside D_1; 1: all of D, as eq. 1 (the paper). `default` replays a quarter to fit its
    CPU budget, so that D_1's on-policy rows weigh about as much as the replayed ones"""
    n_rollout_tasks: int = 400
    """post-training tasks (the first train seeds) the policy is rolled out on (paper: 1,000)"""
    plan_noise_rate: float = 0.25
    """per continuation step of a search plan (`vgmr.data.search_plans`), probability of a random well-formed action
    instead of the expert's: the policy's own continuations at inference are imperfect too"""
    n_rollout_configs: int = 1
    """initial configurations per rollout task (paper: one trajectory per task, 1k in all)"""
    shard_size: int = 20
    """tasks per parquet shard: an interrupted collection loses at most one shard"""


@dataclass
class PlannerConfig:
    """Value-guided multi-path reflection (`vgmr.agents.value_guided`; search and decoding in `vgmr.planner`),
    sections 3.3-3.5."""

    num_paths: int = 4
    """K: imagined futures, one per top-K proposed first action (the beam size)"""
    beam_width: int = 2
    """W: continuations each path proposes at every later depth; the K best of the K x W survive"""
    horizon: int = 3
    """H: imagined steps per path (the paper: 5); derived from data.horizon, the H of the feedback the policy was
    trained on"""
    n_base: int = 1
    """N: top paths by Δd that form the base set of the aggregation"""
    sigma: float = 1.0
    """σ: a non-base path with Δd >= σ is a promising reference, else a suboptimal one"""
    alpha1: float = 0.5
    """α1: weight of the reference in complementary decoding"""
    alpha2: float = 0.5
    """α2: weight of the reference in contrastive decoding"""
    gamma: float = 0.3
    """γ: JSD (natural log) below which a suboptimal reference is still complementary"""
    tie_margin: float = 0.0
    """paths whose Δd is within this margin of the best are tied with it and rank by probability; 0: the paper's
    ranking by Δd alone (a learned critic's floats never tie, so its noise picks among paths it cannot tell apart)"""
    plausibility: float = 0.0
    """β of visual contrastive decoding's plausibility bound: a contrastive combination keeps only the tokens with
    p >= β max p under the base path; 0: the paper's eq. 3"""
    avoid_refused: bool = True
    """an action after which the camera image stayed as it was (the env refused it) is not chosen again at that
    image in the episode: it starts no path, and a reflected answer that repeats it gives way to the best path's first
    action; False: the paper's planner, which a future imagined as a success can lead to repeat it"""
    replay_observed: bool = True
    """imagined paths replay the transitions the episode has shown (image, action -> the image the camera saw next)
    and imagine only the others; False: the paper's planner, which imagines every step"""
    use_trigger: bool = True
    """exit early with the proposal when the trigger's confidence reaches trigger.threshold"""
    never_confident_when_refused_or_tried: bool = True
    """a hand rule over the trigger, part of the episode memory: a proposal that this image refused earlier in
    the episode (with avoid_refused), or that the episode already tried at this image (with replay_observed),
    never exits early, whatever the trigger's confidence. With the memory off, as in the paper's planner, it has
    nothing to read and the trigger alone decides; False: the trigger alone decides with the memory too
    (results/archive/2026-12-21_patch16-memory/trigger_alone/)"""
    aggregation: str = "decode"
    """how the K reflect contexts become one action: decode (eqs. 3-4), best_of_n, majority"""
    value: str = "critic"
    """Δd of each path from the learned critic, or "oracle": the simulator's true Δd"""
    batched: bool = True
    """imagine, propose and decode the K paths together (False: one by one, the speed baseline)"""
    mcts_simulations: int = 50
    """MCTS baseline: simulations per decision"""
    mcts_exploration: float = 1.0
    """MCTS baseline: UCT exploration constant"""

    def inert_fields(self) -> tuple[str, ...]:
        """The fields that shape nothing in this configuration: the hand rule overrules the trigger with what the
        memory found, so without either it is inert. A run record leaves them out, so that their value does not
        set apart episodes that ran alike."""
        memory = self.avoid_refused or self.replay_observed
        return () if self.use_trigger and memory else ("never_confident_when_refused_or_tried",)


@dataclass
class ZeroShotConfig:
    """The zero-shot baseline: any OpenAI-compatible chat endpoint (off unless configured).

    Empty fields fall back to the environment: VGMR_ZERO_SHOT_URL, VGMR_ZERO_SHOT_MODEL,
    and the key from the variable named by `api_key_env`.
    """

    base_url: str = ""
    """endpoint base, e.g. http://127.0.0.1:8000/v1 (POSTs go to {base_url}/chat/completions)"""
    model: str = ""
    """model name sent with every request"""
    api_key_env: str = "OPENAI_API_KEY"
    """environment variable that holds the API key (never stored in configs or results)"""
    timeout_s: float = 120.0
    """seconds to wait for one reply"""


@dataclass
class TrainConfig:
    """One training stage (`vgmr.training.loop.fit`): optimisation, early stopping, budget."""

    batch_size: int = 64
    """examples per optimiser step (the paper: 64 for the critic and the trigger)"""
    lr: float = 3e-4
    """AdamW learning rate"""
    weight_decay: float = 0.01
    """AdamW weight decay"""
    schedule: str = "constant"
    """learning-rate schedule after warm-up: "constant", or "cosine" (decays to 0 at max_epochs)"""
    warmup_steps: int = 0
    """optimiser steps of linear warm-up from 0 to lr"""
    max_epochs: int = 100
    """upper bound on passes over the training split (the paper: at most 100)"""
    patience: int = 5
    """stop after this many epochs without a better validation loss"""
    val_fraction: float = 0.1
    """share of examples held out for validation (the paper: a 9:1 split)"""
    max_minutes: float = 0.0
    """opt-in wall-clock cap for interactive runs, in minutes: training stops at the first step past it, validates and
    finishes (0: none). The presets leave it off: a time cap trains a different model on a faster or busier machine"""
    checkpoint_every: int = 0
    """optimiser steps between mid-epoch checkpoints (0: at epoch ends only)"""
    precision: str = "float32"
    """the precision of training's forward passes: "bfloat16" runs them under `torch.autocast` (the weights, their
    gradients and the optimizer stay float32) where the device computes bfloat16 natively (CPUs with AVX-512 BF16
    or AMX, CUDA GPUs that support it), and in float32 elsewhere, where emulation would take several times as long
    (`vgmr bench stages` times both); `done.json` records the precision a stage trained in"""


@dataclass
class Config:
    """The resolved configuration of one run: a section per component."""

    scale: str = "default"
    """the preset this configuration was built from: smoke, default or paper"""
    seed: int = 0
    """seed of every random generator the run creates"""
    env: EnvConfig = field(default_factory=EnvConfig)
    vlm: VLMConfig = field(default_factory=VLMConfig)
    critic: CriticConfig = field(default_factory=CriticConfig)
    trigger: TriggerConfig = field(default_factory=TriggerConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    validity: ValidityConfig = field(default_factory=ValidityConfig)
    data: DataConfig = field(default_factory=DataConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    zero_shot: ZeroShotConfig = field(default_factory=ZeroShotConfig)
    # The VLM: a cosine schedule over a fixed number of epochs, which the CPU budget sets
    # (early stopping never triggers within it).
    # Budgets are epochs, so that one config trains one model on any machine. The vision tower:
    # 3 epochs (about 6 minutes on 2 cores); longer training read the held-out boards no better.
    train_vision: TrainConfig = field(default_factory=lambda: TrainConfig(lr=1e-3, max_epochs=3))
    """pre-training of the VLM's vision tower on per-piece labels (`vgmr.training.vision`); max_epochs=0 skips it"""
    train_policy: TrainConfig = field(default_factory=lambda: TrainConfig(
        batch_size=32, lr=3e-4, schedule="cosine", warmup_steps=200, max_epochs=2, patience=2))
    """pre-training of the VLM on the demonstrations (BC)"""
    train_posttrain: TrainConfig = field(default_factory=lambda: TrainConfig(
        batch_size=32, lr=2e-4, schedule="cosine", warmup_steps=100, max_epochs=1, patience=1))
    """one round of post-training on D ∪ D_1, ours and ReflectVLM alike, from the pre-trained weights"""
    # The critic and the trigger as in the paper: AdamW, batch 64, early stopping; the critic and
    # the dynamics with the epochs that fit a 2-core CPU's budget (a cosine decay converges the
    # critic within them).
    train_critic: TrainConfig = field(default_factory=lambda: TrainConfig(lr=1e-3, schedule="cosine", max_epochs=4))
    """the critic (MSE on Δd)"""
    train_trigger: TrainConfig = field(default_factory=lambda: TrainConfig(lr=1e-3))
    """the trigger (eq. 6)"""
    train_validity: TrainConfig = field(default_factory=lambda: TrainConfig(lr=1e-3, schedule="cosine", max_epochs=5))
    """the validity model (BCE over the task's actions at every stored state)"""
    # Three epochs over the vision stage's boards and n_gate_boards more (about 15 minutes on 2 cores).
    train_gate_perception: TrainConfig = field(default_factory=lambda: TrainConfig(lr=1e-3, schedule="cosine",
                                                                                   max_epochs=3))
    """the gate's perception head: the vision stage's tower and head trained further on its boards and
    data.n_gate_boards more (`vgmr.training.vision.train_gate_perception`); only the refusal gate reads it"""
    # Its one epoch takes 1-2 hours on a 2-core CPU: a checkpoint every 200 steps bounds what an
    # interrupted run loses to those steps (a resumed epoch replays the same order).
    train_dynamics: TrainConfig = field(default_factory=lambda: TrainConfig(batch_size=32, lr=2e-4, max_epochs=1,
                                                                            checkpoint_every=200))
    """the diffusion dynamics (dynamics.prediction_type says what they learn to predict)"""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


ADDED_FIELDS: dict[str, Any] = {"data.n_validity_configs": 2, "validity.insert_threshold": 0.0,
                                "validity.order_pick_ups": False,
                                "critic.reads_future": True, "dynamics.changed_weight": 1.0,
                                **{f"{section}.precision": "float32" for section in TRAIN_SECTIONS}}
"""fields added after records were written (models trained, episodes run), with the value those records were made
with: a record that lacks one was made with that value"""


def with_added_fields(recorded: dict[str, Any]) -> dict[str, Any]:
    """A config as a record keeps it (`Config.to_dict`, or some of its sections), each section it holds
    completed with the fields added since at the values it was made with (`ADDED_FIELDS`): what an older
    record says in today's terms, to compare with today's config."""
    completed = {name: dict(values) if isinstance(values, dict) else values for name, values in recorded.items()}
    for key, value in ADDED_FIELDS.items():
        section, _, name = key.partition(".")
        if isinstance(completed.get(section), dict):
            completed[section].setdefault(name, value)
    return completed


# Scale presets: overrides of the defaults above, as "section.field" -> value.
PRESETS: dict[str, dict[str, Any]] = {
    "smoke": {
        "env.image_size": 64,
        # Models: the smallest that still exercise every code path, seconds to train.
        "vlm.patch_size": 16,
        "vlm.vision_layers": 2, "vlm.vision_width": 32, "vlm.vision_heads": 2,
        "vlm.text_layers": 2, "vlm.text_width": 64, "vlm.text_heads": 2,
        "critic.hidden_sizes": [8, 8, 16, 16], "critic.embedding_size": 8,
        "trigger.in_features": 64,
        "dynamics.block_out_channels": [8, 16, 16], "dynamics.num_inference_steps": 4,
        "dynamics.guidance_scale": 1.5,
        # Data: a few tasks, seconds to collect; two shards each, so resuming is exercised.
        "data.n_train_tasks": 4, "data.n_configs": 2, "data.n_perception_tasks": 4, "data.n_rollout_tasks": 4,
        "data.shard_size": 2,
        # Training: two short epochs per stage, enough to exercise resuming and early stopping.
        "train_vision.batch_size": 8, "train_vision.max_epochs": 2,
        "train_policy.batch_size": 8, "train_policy.max_epochs": 2,
        "train_posttrain.batch_size": 8, "train_posttrain.max_epochs": 2,
        "train_policy.warmup_steps": 0, "train_posttrain.warmup_steps": 0,
        "train_critic.batch_size": 8, "train_critic.max_epochs": 2,
        "train_trigger.batch_size": 8, "train_trigger.max_epochs": 2,
        "train_dynamics.batch_size": 8, "train_dynamics.max_epochs": 2,
        "validity.hidden_sizes": [8, 8, 16, 16], "validity.embedding_size": 8, "validity.depths": [1, 1, 1, 1],
        "data.n_validity_tasks": 4, "train_validity.batch_size": 8, "train_validity.max_epochs": 2,
        "data.n_trigger_tasks": 4,
        "data.n_gate_boards": 4, "train_gate_perception.batch_size": 8, "train_gate_perception.max_epochs": 2,
        "data.horizon": 2, "planner.num_paths": 2, "planner.mcts_simulations": 4,
    },
    # 16 image tokens an image (patch 24 of 96 px; 36 at patch 16) and bfloat16 where the CPU computes it
    # natively: every stage as one `make reproduce` in 139 and 166 min (two runs) on 2 AVX-512 BF16 cores
    # (docs/reproducing.md)
    "default": {
        "vlm.patch_size": 24,
        **{f"{section}.precision": "bfloat16" for section in TRAIN_SECTIONS},
    },
    "paper": {
        "env.image_size": 128,
        # The paper's models, loaded from local checkpoint directories (no hub access).
        "data.n_train_tasks": 1000, "data.n_rollout_tasks": 1000, "data.shard_size": 50,
        "data.horizon": 5, "data.demo_noise_rate": 0.0, "data.demo_retry_rate": 0.0,
        "data.replay_rate": 1.0,
        "data.describe_source": "demos",  # LLaVA brings its CLIP tower: no vision stage, no perception boards
        "vlm.pretrained_dir": "checkpoints/llava-1.5-13b-hf",
        "vlm.prompt_format": "USER: {prompt} ASSISTANT:", "vlm.dtype": "bfloat16",
        "critic.hidden_sizes": [64, 128, 256, 512], "critic.embedding_size": 64,
        "critic.plan_embedding_size": 0,
        "trigger.in_features": 5120,
        "trigger.inputs": "hidden", "trigger.label": "expert", "trigger.early_stop": "accuracy",  # the paper's trigger
        "dynamics.pretrained_dir": "checkpoints/instruct-pix2pix",
        "dynamics.num_inference_steps": 20, "dynamics.guidance_scale": 7.5, "dynamics.dtype": "float16",
        "planner.avoid_refused": False, "planner.replay_observed": False,  # the paper's planner
        "dynamics.gate_refusals": True,  # without the memory, the gate is what shows a refusal unchanged
        # LLaVA-1.5's fine-tuning learning rate (a 13B model, not a from-scratch one).
        "train_policy.lr": 2e-5, "train_posttrain.lr": 2e-5,
        "train_critic.max_epochs": 100, "train_critic.schedule": "constant", "train_dynamics.max_epochs": 30,
    },
}


# Fields that must equal another one are derived from it, so each value has one home: the
# models see the env's images, and the planner imagines the horizon the feedback was trained on.
DERIVED: dict[str, str] = {"vlm.image_size": "env.image_size", "critic.image_size": "env.image_size",
                           "dynamics.image_size": "env.image_size", "validity.image_size": "env.image_size",
                           "planner.horizon": "data.horizon"}


def _derive(config: Config) -> None:
    for target, source in DERIVED.items():
        (section, name), (from_section, from_name) = target.split("."), source.split(".")
        setattr(getattr(config, section), name, getattr(getattr(config, from_section), from_name))


def load_config(scale: str = "default", **overrides: Any) -> Config:
    """The configuration of `scale` with `overrides` applied; the `DERIVED` fields follow theirs.

    >>> load_config("smoke", env__failure_rate=0.1).env.failure_rate
    0.1
    """
    if scale not in PRESETS:
        raise ValueError(f"unknown scale {scale!r}; allowed: {', '.join(PRESETS)}")
    config = Config(scale=scale)
    for key, value in {**PRESETS[scale], **overrides}.items():
        key = key.replace("__", ".")
        if key in DERIVED:
            raise ValueError(f"{key} is derived from {DERIVED[key]}; allowed: set {DERIVED[key]} instead")
        _set(config, key, value)
    _derive(config)
    validate(config)
    return config


def parse_override(item: str) -> tuple[str, str]:
    """`section__field=value` (or section.field=value), as `load_config` takes it; the value stays
    text, which `load_config` converts to the field's type (so "False" is false and "1.5" no integer).

    >>> parse_override("vlm__patch_size=12")
    ('vlm__patch_size', '12')
    """
    key, sep, value = item.partition("=")
    if not sep:
        raise ValueError(f"--set {item!r}; allowed: section__field=value, e.g. data__n_train_tasks=20")
    return key, value


def config_from_dict(data: dict[str, Any]) -> Config:
    """Rebuild a `Config` saved with `Config.to_dict` (checks every key)."""
    config = Config(scale=data.get("scale", "default"))
    for key, value in data.items():
        if isinstance(value, dict):
            for name, item in value.items():
                _set(config, f"{key}.{name}", item)
        else:
            _set(config, key, value)
    validate(config)
    return config


def _set(config: Config, key: str, value: Any) -> None:
    """Set `section.field` (or a top-level field) on `config` as the field's type, naming what is allowed."""
    *section_path, name = key.split(".")
    if len(section_path) > 1:
        raise ValueError(f"config key {key!r} is nested too deeply; use section.field")
    target: Any = config
    if section_path:
        if section_path[0] not in _sections():
            raise ValueError(f"unknown config section {section_path[0]!r}; allowed: {', '.join(_sections())}")
        target = getattr(config, section_path[0])
    allowed = [f.name for f in dataclasses.fields(target)]
    if name not in allowed or (not section_path and name in _sections()):
        where = f"section {section_path[0]!r}" if section_path else "the top level"
        raise ValueError(f"unknown config field {name!r} in {where}; allowed: {', '.join(allowed)}")
    setattr(target, name, typed(key, value, field_types(type(target))[name]))


def _sections() -> list[str]:
    return [f.name for f in dataclasses.fields(Config) if f.name not in ("scale", "seed")]


def train_section_fields(config: Config, section: str) -> dict[str, Any]:
    """The fields of the training section `section` ("train_policy", ...) as a stage's fingerprint
    hashes them: a field added since (`ADDED_FIELDS`) left out while it holds the value it was
    added with, so that what was trained before it existed stays up to date."""
    values = dataclasses.asdict(getattr(config, section))
    return {name: value for name, value in values.items()
            if f"{section}.{name}" not in ADDED_FIELDS or ADDED_FIELDS[f"{section}.{name}"] != value}


def training_fields(section: Any) -> dict[str, Any]:
    """The fields of a component config that its training reads: what a stage's fingerprint
    hashes. A class's `INFERENCE_FIELDS` (the proposal width, the exit threshold, the
    sampler's steps, guidance and precision) change how a trained model is used, not its weights, so
    changing them retrains nothing."""
    skip = getattr(section, "INFERENCE_FIELDS", ())
    return {name: value for name, value in dataclasses.asdict(section).items() if name not in skip}


def with_inference_fields(stored: Any, run: Any) -> Any:
    """A trained model's `stored` config with the `INFERENCE_FIELDS` of the `run`'s config:
    the weights keep the settings they were trained with, use follows the run."""
    return dataclasses.replace(stored, **{name: getattr(run, name) for name in type(stored).INFERENCE_FIELDS})


def describe_config() -> str:
    """Every section and field as Markdown (docs/configuration.md): a table per section with the
    field's value at `default`, at `smoke` and `paper` where their preset differs, and its docstring.

    The docstrings are read from this module's source (the string under each field), so the page
    cannot drift from the code; a test checks that docs/configuration.md contains this text.
    """
    import ast
    from pathlib import Path

    tree = ast.parse(Path(__file__).read_text(encoding="utf-8"))
    docs: dict[str, dict[str, str]] = {}
    for node in tree.body:
        if isinstance(node, ast.ClassDef):
            fields, body = {}, node.body
            for item, after in zip(body, body[1:]):
                if (isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)
                        and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)):
                    fields[item.target.id] = " ".join(str(after.value.value).split())
            docs[node.name] = fields
    scales = {name: load_config(name) for name in ("default", "smoke", "paper")}

    def value(config: Config, section: str | None, name: str) -> Any:
        return getattr(getattr(config, section) if section else config, name)

    def cell(item: Any) -> str:
        return "`" + json.dumps(item, ensure_ascii=False).replace("|", "\\|") + "`"

    def table(section: str | None, cls: type) -> list[str]:
        lines = ["| field | default | smoke | paper | meaning |", "|---|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            if section is None and f.name not in ("scale", "seed"):
                continue
            base = value(scales["default"], section, f.name)
            others = [value(scales[s], section, f.name) for s in ("smoke", "paper")]
            shown = ["" if other == base else cell(other) for other in others]
            doc = docs.get(cls.__name__, {}).get(f.name, "").replace("|", "\\|")
            lines.append(f"| `{f.name}` | {cell(base)} | {shown[0]} | {shown[1]} | {doc} |")
        return lines

    out = ["### Top level", "", *table(None, Config)]
    for f in dataclasses.fields(Config):
        if f.name in ("scale", "seed"):
            continue
        cls = type(getattr(scales["default"], f.name))
        summary = (cls.__doc__ or "").strip().split("\n\n")[0]  # its first paragraph, which may wrap
        about = docs["Config"].get(f.name) or " ".join(summary.split())
        about = about[:1].upper() + about[1:]
        out += ["", f"### `{f.name}`", "", about, "", *table(f.name, cls)]
    return "\n".join(out) + "\n"
