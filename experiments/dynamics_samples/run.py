"""Probe: what do the trained dynamics imagine, and at which noise levels do they read the current image?

On consecutive expert frames of held-out tasks (the action between them known), it measures
(1) the PSNR of `imagine` against the true next frame, at several DDIM step counts, beside the
PSNR of copying the current frame, and the MSE on the pixels the action changes alone, where a
copy is wrong; (2) per diffusion timestep t, the MSE of the next frame the model
implies from its prediction (for the noise: x0 = (x_t - sqrt(1 - a_t) eps) / sqrt(a_t)), beside
copying the current frame. A model that reads its conditioning image implies an x0 near the
current frame at every t. (3) At the same states, for an insertion the env refuses (the image
stays), the share of pixels the model changes anyway, and of states where it changes over 1 %:
there it draws a blocked insertion succeeding. And the milliseconds per imagined image.

    python experiments/dynamics_samples/run.py [--pairs 24] [--dynamics DIR] [--out FILE.json]
"""

import argparse
import dataclasses
import itertools
import json
import time

import numpy as np
import torch

from vgmr.config import load_config
from vgmr.env import all_actions, parse_action
from vgmr.env.rules import transition
from vgmr.evaluation.accuracy import expert_steps
from vgmr.evaluation.validation import psnr
from vgmr.models.common import to_float_images
from vgmr.models.dynamics import DiffusionDynamics, action_ids
from vgmr.provenance import run_info, write_json_atomic
from vgmr.seeds import load_seeds
from vgmr.training.pipeline import Pipeline

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--pairs", type=int, default=24, help="consecutive expert frame pairs at most")
parser.add_argument("--dynamics", help="a directory written by DiffusionDynamics.save_pretrained "
                                        "(default: the pipeline's trained or shipped dynamics)")
parser.add_argument("--out", help="write the metrics here as JSON, with the config and revision")
args = parser.parse_args()

cfg = load_config("default")
steps = list(itertools.islice(expert_steps(load_seeds("heldout"), 1, cfg.env.level, cfg.env.image_size),
                              2 * args.pairs))
pairs = [(a, b) for a, b in zip(steps, steps[1:]) if a.obs["task"] == b.obs["task"]][:args.pairs]
current = np.stack([a.obs["image"] for a, _ in pairs])  # (N, H, W, 3) uint8
after = np.stack([b.obs["image"] for _, b in pairs])
actions = [a.action for a, _ in pairs]
# the pixels the action changes: there a copy of the current frame is wrong, and an imagined
# frame is right only if the model draws the action's effect
changed = np.abs(current.astype(int) - after.astype(int)).max(axis=-1) > 25  # (N, H, W)


def refused_insert(step) -> str | None:
    """An insertion the env refuses at this expert state (the image must stay), if there is one."""
    task, state = step.obs["task"], step.obs["state"]
    refused = [action for action in all_actions(task.colors) if action.startswith("insert")
               and transition(task, state, parse_action(action, task.colors))[1] is not None]
    return refused[0] if refused else None


# at the same states, an insertion the env refuses: a model that draws it succeeding changes pixels
refusals = [(a.obs["image"], action) for a, _ in pairs if (action := refused_insert(a))]
refused_current = np.stack([image for image, _ in refusals])  # (M, H, W, 3)


def changed_mse(images: np.ndarray) -> float:
    error = ((images.astype(float) - after.astype(float)) / 127.5) ** 2  # (N, H, W, 3) on the [-1, 1] scale
    return float(error[changed].mean())


metrics = {"pairs": len(pairs), "refused_inserts": len(refusals),
           "psnr_copy_current": float(psnr(current, after).mean()), "changed_pixels": float(changed.mean()),
           "changed_mse_copy_current": changed_mse(current)}
dynamics = (DiffusionDynamics.from_pretrained(args.dynamics, run=cfg.dynamics) if args.dynamics
            else Pipeline(cfg, "results").load_dynamics())  # loaded once; the step count is a sampling field
for n in (1, 2, 5, 20, 50):
    dynamics.config = dataclasses.replace(dynamics.config, num_inference_steps=n)
    start = time.perf_counter()
    imagined = dynamics.imagine(current, actions, generator=torch.Generator().manual_seed(0))
    metrics[f"ms_per_image_{n}_steps"] = 1000 * (time.perf_counter() - start) / len(pairs)
    metrics[f"psnr_imagined_{n}_steps"] = float(psnr(imagined, after).mean())
    refused_after = dynamics.imagine(refused_current, [action for _, action in refusals],
                                     generator=torch.Generator().manual_seed(0))
    drawn = np.abs(refused_after.astype(int) - refused_current.astype(int)).max(axis=-1) > 25  # (M, H, W)
    metrics[f"refused_changed_pixels_{n}_steps"] = float(drawn.mean())
    metrics[f"refused_drawn_{n}_steps"] = float((drawn.mean(axis=(1, 2)) > 0.01).mean())
    metrics[f"changed_mse_imagined_{n}_steps"] = changed_mse(imagined)

x_now, x_next = to_float_images(current, "cpu"), to_float_images(after, "cpu")  # (N, 3, H, W) in [-1, 1]
labels, generator = action_ids(actions, "cpu"), torch.Generator().manual_seed(0)
metrics["mse_copy_current"] = float(((x_now - x_next) ** 2).mean())
for t in (10, 100, 300, 600, 900, 999):
    noise = torch.randn(x_next.shape, generator=generator)
    timesteps = torch.full((len(pairs),), t)
    noisy = dynamics.scheduler.add_noise(x_next, noise, timesteps)
    with torch.no_grad():
        prediction = dynamics.predict(noisy, x_now, timesteps, labels)
    alpha = dynamics.scheduler.alphas_cumprod[t]
    implied = {"epsilon": (noisy - (1 - alpha).sqrt() * prediction) / alpha.sqrt(),
               "v_prediction": alpha.sqrt() * noisy - (1 - alpha).sqrt() * prediction,
               "sample": prediction}[dynamics.scheduler.config.prediction_type].clamp(-1, 1)
    metrics[f"t{t}"] = {"implied_next_mse": float(((implied - x_next) ** 2).mean())}
print(json.dumps(metrics, indent=1))
if args.out:
    write_json_atomic(args.out, run_info(cfg, metrics=metrics))
