"""Column specifications of every dataset kind: name -> arrow type + what it holds.

Each kind is a parquet dataset (a directory of shards). Images are PNG bytes (uint8 RGB,
square, `image_size` pixels); states and tasks are JSON text (`State.to_dict()`,
`Task.to_dict()`), so that any row can be replayed and its labels checked against the
expert without this package. `describe()` prints the tables that the README shows.

Step-indexed kinds (demos, propose, reflect, reflect_image) share `COMMON`: one row per
time step t of an episode, identified by (task_seed, config, step).
"""

from __future__ import annotations

from dataclasses import dataclass

import pyarrow as pa


@dataclass(frozen=True)
class Column:
    """One column of a dataset kind."""

    name: str
    """column name in the parquet files"""
    type: pa.DataType
    """arrow type the reader requires"""
    doc: str
    """what the column holds (for the README and error messages)"""


_JSON, _PNG = pa.string(), pa.binary()

COMMON = (
    Column("task_seed", pa.int64(), "seed of the task (`generate_task(seed, level, config)`)"),
    Column("config", pa.int32(), "initial-configuration index of the task"),
    Column("step", pa.int32(), "time step t within the episode (0 = initial state)"),
    Column("task", _JSON, "the task as JSON (`Task.to_dict()`)"),
    Column("state", _JSON, "s_t as JSON (`State.to_dict()`)"),
    Column("goal_image", _PNG, "I_g, PNG"),
    Column("image", _PNG, "I_t, PNG"),
    Column("history", pa.list_(pa.string()), "the last `data.history_len` executed actions before t, oldest first"),
    Column("expert_action", pa.string(), "a*_t = Expert(task).act(s_t), the training target"),
    Column("distance", pa.int32(), "d(s_t, s_g) = Expert(task).distance(s_t)"),
)

_PLAN = Column("plan", pa.list_(pa.string()),
               "a_{t:t+H'-1}: the actions the trajectory executed from t (learner's or expert's), "
               "H' = min(H, T - t), cut at the episode's end (critic rows of source search: a reflect row's plan)")
_FUTURE_STATE = Column("future_state", _JSON, "s_{t+H'} as JSON")
_DELTA_D = Column("delta_d", pa.int32(), "Δd^(H) = d(s_t) - d(s_{t+H'}), relabelled after the episode ended")

KINDS: dict[str, tuple[Column, ...]] = {
    # Expert demonstrations on the train seeds: pre-training data of the VLM.
    "demos": COMMON + (
        Column("action", pa.string(),
               "a_t, the executed action: a*_t, or a non-expert one with probability data.demo_noise_rate, or with "
               "probability data.demo_retry_rate an attempt to insert the piece in hand that the expert would "
               "not insert"),
        Column("failed", pa.bool_(), "the executed action failed (only with data.demo_failure_rate > 0)"),
    ),
    # Algorithm 1, propose samples ((I_g, I_t), a*_t).
    "propose": COMMON + (
        Column("learner_action", pa.string(), "a^L_t, what the policy proposed at s_t"),
        Column("action", pa.string(), "a_t, the executed action: a^L_t with probability p, else a*_t"),
        Column("from_learner", pa.bool_(), "a_t is the learner's action (the p-coin came up learner)"),
    ),
    # Ours: reflect samples ((I_g, I_t, Δd_k, plan_k), answer), K per rollout step, shaped like
    # the planner's search at inference (`vgmr.data.search_plans`).
    "reflect": COMMON + (
        Column("plan", pa.list_(pa.string()),
               "plan_k: the policy's k-th proposal at s_t, then H - 1 expert actions, each replaced by a random "
               "well-formed action with probability data.plan_noise_rate"),
        Column("future_state", _JSON, "s_{t+H} after the plan by the rules (ε = 0), as JSON"),
        Column("delta_d", pa.int32(), "Δd_k = d(s_t) - d(s_{t+H}) of the plan"),
        Column("path", pa.int32(), "k: the rank of the plan's first action among the policy's proposals (0 = top)"),
        Column("answer", pa.string(), "the training target: the plan's first action when it is optimal, else a*_t"),
    ),
    # ReflectVLM's reflect samples from the same rollouts: the future image instead of Δd.
    "reflect_image": COMMON + (
        _PLAN, _FUTURE_STATE,
        Column("future_image", _PNG, "I_{t+H'}, the image after executing the plan, PNG"),
    ),
    # Critic (I_t, I_{t+H}, I_g) -> Δd, from post-training rollouts and expert demos.
    "critic": (
        Column("source", pa.string(),
               "where the row comes from: demos or rollouts (the executed plan), or search (a plan of a reflect row)"),
        Column("task_seed", pa.int64(), COMMON[0].doc),
        Column("config", pa.int32(), COMMON[1].doc),
        Column("step", pa.int32(), COMMON[2].doc),
        Column("task", _JSON, COMMON[3].doc),
        Column("state", _JSON, COMMON[4].doc),
        Column("goal_image", _PNG, COMMON[5].doc),
        Column("image", _PNG, COMMON[6].doc),
        _PLAN, _FUTURE_STATE,
        Column("future_image", _PNG, "I_{t+H'}, PNG"),
        _DELTA_D,
    ),
    # Dynamics transitions (I_t, a_t, I_{t+1}), including invalid and failed actions.
    "dynamics": (
        Column("source", pa.string(),
               "which action: expert / noise (executed in a demo), learner / expert (executed in a "
               "rollout) or random (an extra branch from s_t, not executed)"),
        Column("task_seed", pa.int64(), COMMON[0].doc),
        Column("config", pa.int32(), COMMON[1].doc),
        Column("step", pa.int32(), COMMON[2].doc),
        Column("task", _JSON, COMMON[3].doc),
        Column("state", _JSON, COMMON[4].doc),
        Column("image", _PNG, COMMON[6].doc),
        Column("action", pa.string(), "a_t, the action applied to s_t"),
        Column("next_state", _JSON, "s_{t+1} as JSON (equal to s_t when the action is invalid)"),
        Column("next_image", _PNG, "I_{t+1}, PNG"),
        Column("valid", pa.bool_(), "the action parsed and its preconditions held"),
        Column("failed", pa.bool_(), "the action was valid but failed (a failed insert drops the piece lying)"),
    ),
    # Boards for the validity model: the states of noisy expert episodes, and beside each state with an empty hand the
    # same board with a random off-board piece in the hand (`vgmr.data.validity`).
    "boards": (
        Column("task_seed", pa.int64(), COMMON[0].doc),
        Column("config", pa.int32(), COMMON[1].doc),
        Column("step", pa.int32(), COMMON[2].doc),
        Column("variant", pa.bool_(), "the board with a piece put in the hand, not a state the episode reached"),
        Column("task", _JSON, COMMON[3].doc),
        Column("state", _JSON, COMMON[4].doc),
        Column("goal_image", _PNG, COMMON[5].doc),
        Column("image", _PNG, "the image of the row's state, PNG"),
    ),
    # Trigger (what it reads of a proposal -> 1 if the proposal is optimal): written by the trigger stage under
    # data/trigger/, one row per state of the post-trained policy's closed-loop episodes, because it needs that VLM.
    "trigger": (
        Column("task_seed", pa.int64(), COMMON[0].doc),
        Column("config", pa.int32(), COMMON[1].doc),
        Column("step", pa.int32(), COMMON[2].doc),
        Column("decision", pa.string(), "held, pick or unblock: what the state asks (a piece in hand, the next piece "
                                        "to pick up, a blocking piece to take out first)"),
        Column("hidden", pa.list_(pa.float32()), "e_t, last-layer hidden state of the proposal's last output token"),
        Column("log_probs", pa.list_(pa.float64()),
               "sequence log-probabilities of the W candidates the planner proposes, best first"),
        Column("proposal", pa.string(), "the proposed action (the top candidate)"),
        Column("expert_action", pa.string(), COMMON[8].doc),
        Column("advantage", pa.int32(), "d(s_t) - d(s_t+1) of the proposal (ε = 0; 0 when the env refuses it)"),
        Column("label", pa.int8(), "1 when the proposal is optimal (advantage 1), else 0"),
        Column("equals_expert", pa.int8(), "1 when the proposal equals the expert action, else 0"),
    ),
}

# Columns holding PNG bytes: `write_shard` encodes arrays there, `ImageDataset` decodes them.
IMAGE_COLUMNS = frozenset({"goal_image", "image", "future_image", "next_image"})


def columns(kind: str) -> tuple[Column, ...]:
    """The columns of dataset `kind`; an unknown kind names the allowed ones."""
    if kind not in KINDS:
        raise ValueError(f"unknown dataset kind {kind!r}; allowed: {', '.join(KINDS)}")
    return KINDS[kind]


def schema(kind: str) -> pa.Schema:
    """The arrow schema of dataset `kind`, column docs as field metadata."""
    return pa.schema([pa.field(c.name, c.type, metadata={"doc": c.doc}) for c in columns(kind)])


def describe(kind: str) -> str:
    """A markdown table of the columns of `kind`."""
    lines = [f"**{kind}**", "", "| column | type | meaning |", "|---|---|---|"]
    lines += [f"| `{c.name}` | {c.type} | {c.doc} |" for c in columns(kind)]
    return "\n".join(lines)
