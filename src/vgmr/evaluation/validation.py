"""Validation metrics of the trained critic, trigger and dynamics, on held-out rows.

Each function takes the model and the rows it never trained on (`validation_rows` gives the
same 9:1 split that `vgmr.training.loop.fit` held out) and returns plain numbers:

- critic: mean absolute error of Δd and the Pearson correlation of predicted and true Δd;
- trigger: precision and recall of "the proposal is right" at the configured threshold;
- dynamics: PSNR of imagined versus true frames (one step, and H steps along a stored
  plan), and the share of imagined H-step futures on which the critic's Δd has the sign of
  the true Δd (beside the same share on the true futures, its ceiling).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from vgmr.config import TrainConfig
from vgmr.models import Critic, Trigger
from vgmr.models.dynamics import Dynamics
from vgmr.training.loop import split_indices


def validation_rows(dataset: Dataset, config: TrainConfig, seed: int, limit: int | None = None) -> list[Any]:
    """The rows `fit` held out for validation (at most `limit`, evenly spread)."""
    _, val = split_indices(len(dataset), config.val_fraction, seed)
    if limit is not None and len(val) > limit:
        val = [val[i] for i in np.linspace(0, len(val) - 1, limit).round().astype(int)]
    return [dataset[i] for i in val]


@torch.no_grad()
def critic_predictions(critic: Critic, images: np.ndarray, futures: np.ndarray, goals: np.ndarray,
                       plans: Sequence[Sequence[str]], batch_size: int = 64) -> np.ndarray:
    critic.eval()
    out = [critic(images[i:i + batch_size], futures[i:i + batch_size], goals[i:i + batch_size],
                  plans[i:i + batch_size]).cpu().numpy()
           for i in range(0, len(images), batch_size)]
    return np.concatenate(out)


def critic_metrics(critic: Critic, rows: dict[str, Any]) -> dict[str, float]:
    """MAE and Pearson r of the critic's Δd on stacked critic rows (`stack_rows`: image,
    future_image, goal_image, plan, delta_d)."""
    truth = np.asarray(rows["delta_d"], dtype=np.float64)
    predicted = critic_predictions(critic, rows["image"], rows["future_image"], rows["goal_image"], rows["plan"])
    return {"mae": float(np.abs(predicted - truth).mean()), "pearson_r": _pearson(predicted, truth), "n": len(truth)}


def trigger_metrics(trigger: Trigger, features: torch.Tensor, labels: torch.Tensor) -> dict[str, float]:
    """Precision, recall and accuracy of early exit at `trigger.config.threshold` (`features`: what it reads)."""
    exit_ = (trigger.predict(features).cpu() >= trigger.config.threshold).numpy()
    right = labels.cpu().numpy() > 0.5
    true_positive = float((exit_ & right).sum())
    return {"threshold": trigger.config.threshold, "precision": true_positive / max(exit_.sum(), 1),
            "recall": true_positive / max(right.sum(), 1), "accuracy": float((exit_ == right).mean()),
            "exit_rate": float(exit_.mean()), "positive_rate": float(right.mean()), "n": len(right)}


def psnr(imagined: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Peak signal-to-noise ratio in dB of uint8 images (N, H, W, 3), one value per image."""
    error = ((imagined.astype(np.float64) - truth.astype(np.float64)) ** 2).reshape(len(truth), -1).mean(1)
    return 10 * np.log10(255.0 ** 2 / np.maximum(error, 1e-10))


def imagine_plans(dynamics: Dynamics, images: np.ndarray, plans: Sequence[Sequence[str]],
                  batch_size: int = 32, goal_images: np.ndarray | None = None,
                  generator: torch.Generator | None = None) -> np.ndarray:
    """The frames after each plan, imagined step by step from `images` (rows whose plan has
    ended keep their last frame). A refusal gate reads `goal_images` (one per row); `generator`
    draws the diffusion noise."""
    frames = images.copy()
    noise = {} if generator is None else {"generator": generator}
    for depth in range(max(len(plan) for plan in plans)):
        active = [i for i, plan in enumerate(plans) if depth < len(plan)]
        for start in range(0, len(active), batch_size):
            rows = active[start:start + batch_size]
            goals = {} if goal_images is None else {"goal_images": goal_images[rows]}
            frames[rows] = dynamics.imagine(frames[rows], [plans[i][depth] for i in rows], **goals, **noise)
    return frames


def dynamics_metrics(dynamics: Dynamics, critic: Critic, transitions: dict[str, Any],
                     futures: dict[str, Any]) -> dict[str, float]:
    """PSNR on one-step `transitions` (image, action, next_image) and on H-step `futures`
    (critic rows with their plan), and the critic's Δd sign agreement on imagined futures;
    both stacked by `stack_rows`."""
    next_frames = imagine_plans(dynamics, transitions["image"], [[action] for action in transitions["action"]])
    images, goals, true_futures = futures["image"], futures["goal_image"], futures["future_image"]
    imagined = imagine_plans(dynamics, images, futures["plan"])
    truth = np.sign(futures["delta_d"])

    def sign_agreement(frames: np.ndarray) -> float:
        # Rounded as the planner verbalises it: |Δd| < 0.5 reads "does not change the distance".
        predicted = critic_predictions(critic, images, frames, goals, futures["plan"])
        return float((np.sign(np.round(predicted)) == truth).mean())

    return {"psnr_next": float(psnr(next_frames, transitions["next_image"]).mean()),
            "psnr_future": float(psnr(imagined, true_futures).mean()),
            "sign_agreement_imagined": sign_agreement(imagined), "sign_agreement_true": sign_agreement(true_futures),
            "n_transitions": len(next_frames), "n_futures": len(imagined)}


def write_validation(pipeline: Any, task_seeds: Sequence[int], limit: int = 256, per_task: int = 7,
                     processes: int = 1) -> tuple[dict, Path]:
    """`validate_pipeline`, saved with the config, revision, seeds and `validation_inputs` as
    <results>/<scale>/validation.json. A file that already holds the metrics of the same config and
    inputs is read back instead: a resumed `make reproduce` reruns the pipeline notebook, and
    measuring again would cost it minutes (8 at `default`) for the same numbers."""
    from vgmr.errors import read_json
    from vgmr.provenance import json_values, run_info, write_record_if_changed

    out = pipeline.root / "validation.json"
    record = run_info(pipeline.config, task_seeds=list(task_seeds), limit=limit, per_task=per_task,
                      inputs=validation_inputs(pipeline, processes))
    if out.is_file():
        old = read_json(out, "delete it: `vgmr validate` measures it again")
        if all(old.get(key) == json_values(record[key]) for key in ("config", "task_seeds", "limit", "per_task",
                                                                     "inputs")):
            print(f"validate: {out} holds these models' metrics on these tasks: read back, not measured again "
                  "(delete it to measure again)", flush=True)
            return old["metrics"], out
    metrics = validate_pipeline(pipeline, task_seeds, limit=limit, per_task=per_task, processes=processes)
    write_record_if_changed(out, {**record, "metrics": metrics})
    return metrics, out


def validation_inputs(pipeline: Any, processes: int) -> dict[str, Any]:
    """What `validate_pipeline` reads besides the config and the tasks: the fingerprint and the
    weights' digest of every finished model (trained or shipped), the datasets on the disk (the
    split metrics need them) and the processes the closed-loop states are split over."""
    from vgmr.training.pipeline import MODEL_STAGES

    store = pipeline.store
    finished = [stage for stage in MODEL_STAGES if store.has_model(stage)]
    return {"models": {stage: store.fingerprint(stage) for stage in finished},
            "weights": {stage: store.weights_digest(stage) for stage in finished},
            "datasets": sorted(path.parent.name for path in (pipeline.root / "data").glob("*/manifest.json")),
            "processes": processes}


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    if x.std() == 0 or y.std() == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def validate_pipeline(pipeline: Any, heldout_seeds: Sequence[int], limit: int = 256, per_task: int = 7,
                      processes: int = 1) -> dict[str, dict[str, Any]]:
    """Every model of a trained pipeline on held-out data.

    On `heldout_seeds` (configuration 0): the proposal accuracy of the three policies on the
    expert's states, how well the pre- and post-trained ones describe those states
    ("describe_<policy>", when trained to), what the pre-trained vision tower's head reads there
    ("vision", when the vision stage ran), and the imagination diagnostics of
    `vgmr.evaluation.imagination` on the post-trained policy's own closed-loop states ("closed_loop":
    `per_task` states a task, split over `processes`; with whether the reflect prompt reads its
    feedback, "feedback_sensitivity"), and the trigger on every state of those episodes
    ("trigger_closed_loop": `vgmr.evaluation.trigger_diagnostics`). Where the pipeline's datasets are
    on the disk, the critic, the trigger and the dynamics on their validation splits (at most `limit`
    rows each); a fresh clone has the shipped models but not their data, and skips those ("skipped")."""
    from vgmr.evaluation.accuracy import describe_accuracy, proposal_accuracy, vision_accuracy
    from vgmr.evaluation.imagination import closed_loop_diagnostics
    from vgmr.evaluation.trigger_diagnostics import trigger_report

    cfg = pipeline.config
    policies = {name: pipeline.load_policy(name) for name in ("pretrain", "posttrain", "reflectvlm")}
    where = (heldout_seeds, 1, cfg.env.level, cfg.env.image_size)
    metrics: dict[str, Any] = {}
    for name, policy in policies.items():
        with _announced(f"proposal accuracy of {name}"):
            metrics[name] = proposal_accuracy(policy, *where)
    if cfg.data.describe_rate > 0:  # what the vision tower reads off the images
        for name in ("pretrain", "posttrain"):
            with _announced(f"describe accuracy of {name}"):
                metrics[f"describe_{name}"] = describe_accuracy(policies[name], *where)
    if pipeline.uses_vision_stage():
        with _announced("vision tower"):
            metrics["vision"] = vision_accuracy(pipeline.load_vision(), *where)
    with _announced("closed-loop imagination and trigger"):  # one play of each episode for both
        metrics["closed_loop"], rows = closed_loop_diagnostics(cfg, str(pipeline.root.parent), list(heldout_seeds),
                                                               per_task, processes, trigger_rows=True)
        metrics["trigger_closed_loop"] = trigger_report(pipeline.load_trigger(), rows)
    missing = [name for name in ("demos", "rollouts", "trigger")
               if not (pipeline.data_dir(name) / "manifest.json").is_file()]
    if missing:
        metrics["skipped"] = {"datasets_missing": missing,
                              "why": "the critic, trigger and dynamics validation splits need the datasets they were "
                                     "trained on; `vgmr train all` collects them"}
        return metrics
    return {**metrics, **_split_metrics(pipeline, limit)}


@contextlib.contextmanager
def _announced(name: str) -> Iterator[None]:
    """Print one line when the validation of `name` starts and one when it ends, so that a long
    `vgmr validate` shows where it is."""
    start = time.perf_counter()
    print(f"validate: {name} ...", flush=True)
    yield
    print(f"validate: {name} done in {time.perf_counter() - start:.0f} s", flush=True)


def _split_metrics(pipeline: Any, limit: int) -> dict[str, dict[str, float]]:
    """The critic, the trigger and the dynamics on their validation splits (at most `limit` rows each)."""
    from vgmr.evaluation.trigger_diagnostics import read_trigger_states
    from vgmr.training import components

    cfg = pipeline.config
    critic = pipeline.load_critic()
    sources = [pipeline.data_dir(name) / "critic" for name in ("demos", "rollouts")]
    critic_rows = components.stack_rows(validation_rows(
        components.image_rows(sources, "critic", components.CRITIC_COLUMNS), cfg.train_critic, cfg.seed, limit))
    metrics = {"critic": critic_metrics(critic, critic_rows)}
    trigger = pipeline.load_trigger()
    rows = read_trigger_states(pipeline.data_dir("trigger") / "trigger")
    features, labels = components.trigger_examples(trigger, rows)
    _, val = split_indices(len(labels), cfg.train_trigger.val_fraction, cfg.seed)
    metrics["trigger"] = trigger_metrics(trigger, features[val], labels[val])
    sources = [pipeline.data_dir(name) / "dynamics" for name in ("demos", "rollouts")]
    transitions = components.stack_rows(validation_rows(
        components.image_rows(sources, "dynamics", components.DYNAMICS_COLUMNS), cfg.train_dynamics, cfg.seed, limit))
    # the UNet alone: its validation rows carry no goal images for the validity model to read
    metrics["dynamics"] = dynamics_metrics(pipeline.load_dynamics(gate=False), critic, transitions, critic_rows)
    return metrics
