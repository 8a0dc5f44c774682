"""Imagination on the policy's own closed-loop states, with the episode memory off (the paper's planner).

The states are those the post-trained policy meets when its top proposal is executed on held-out
tasks, each labelled with the expert's action (`policy_steps`). At each state:

- dynamics: the planner's K first actions imagined one step ahead, against the env's next image:
  PSNR where the env accepts the action, and how often a refused action is drawn as a change
  (> 1 % of the pixels) or an accepted one as no change; for the UNet alone ("unet") and behind
  the validity model's gate ("gated"), the dynamics the paper's planner runs with here;
- critic: the K paths of the planner's search (gated futures), valued on their imagined futures and on the true
  futures of the same plans: the share of the pairs with different true Δd that each orders as
  the truth does, and the estimate on paths whose first action the env refuses;
- plans: along the same paths, how often the policy proposes at an imagined image the next action it
  proposes at the true one (`continuation_counts`): the reflect prompt reads the plans and their Δd, not
  the imagined images;
- reflection: {oracle, critic} x {sim, diffusion (gated)}, reflecting at every state with the memory off:
  how often the answer is optimal, and the optimal proposals it broke and the others it fixed. The search
  does not depend on the value: each kind of futures is searched once a state, and both values and the
  critic's ranking read the same paths;
- feedback: whether the reflect prompt reads its Δd, on the plans of the search on true futures
  (`vgmr.evaluation.accuracy.feedback_counts`).

With `futures=(*FUTURES, PERFECT_GATE)` the critic and reflection also run on the UNet's futures behind
a perfect gate (`SimGatedDynamics`: the env's rules say which actions change nothing): what a learned
gate could give at best, against the UNet's drawing of the accepted actions.

`diagnose_task` does one task and returns raw counts, so that tasks can be split over processes;
`summarize` turns the merged counts into the metrics and `table` into readable lines.
`first_action_batches` gives the same states' first actions, batched, to the probes that score them
(experiments/validity_gate, gate_verdicts).
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from vgmr.config import Config
from vgmr.env import AssemblyEnv, Expert, generate_task
from vgmr.env.rules import next_state
from vgmr.evaluation.accuracy import (
    ExpertStep,
    decision_kind,
    feedback_counts,
    feedback_shares,
    ranked_pairs,
    reflection_counts,
)
from vgmr.models import Context, Critic, Dynamics, SimDynamics, VLMPolicy
from vgmr.models.common import seeded
from vgmr.models.dynamics import CHANGED_LEVEL, SimGatedDynamics
from vgmr.planner.search import ImaginedPath

CHANGED_SHARE = 0.01
"""an image counts as changed when more than this share of its pixels changed"""
VALUES, FUTURES = ("oracle", "critic"), ("sim", "diffusion")
PERFECT_GATE = "sim_gated"
"""the futures of the UNet behind the env's own verdict on refusals (`SimGatedDynamics`)"""


def changed(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """bool (N,): whether each uint8 (N, H, W, 3) image pair differs in over `CHANGED_SHARE` of its pixels."""
    moved = np.abs(before.astype(np.int16) - after.astype(np.int16)).max(axis=-1) > CHANGED_LEVEL  # (N, H, W)
    return moved.mean(axis=(1, 2)) > CHANGED_SHARE


def policy_steps(policy: VLMPolicy, seed: int, config: Config, per_task: int) -> list[ExpertStep]:
    """At most `per_task` states (evenly spread) of the policy's closed-loop episode on task `seed`
    (configuration 0): its top proposal executed, each state labelled with the expert's action."""
    return evenly_spread(episode_steps(policy, seed, config), per_task)


def step_context(step: ExpertStep) -> Context:
    """What the policy reads at `step`."""
    return Context(step.obs["goal_image"], step.obs["image"], step.history, step.obs["colors"])


def first_actions(policy: VLMPolicy, step: ExpertStep, width: int) -> list[str]:
    """The planner's first actions at `step`: the policy's `width` best proposals, best first."""
    return policy.propose([step_context(step)], width=width)[0].actions


@dataclasses.dataclass(frozen=True)
class FirstActions:
    """The planner's first actions at one closed-loop state, with the inputs a batched model scores them on."""

    step: ExpertStep
    actions: list[str]
    """`first_actions` at `step`, best first"""
    images: np.ndarray
    """uint8 (K, H, W, 3): the state's image once per action"""
    goals: np.ndarray
    """uint8 (K, H, W, 3): the goal image once per action"""


def first_action_batches(policy: VLMPolicy, seeds: Iterable[int], config: Config, per_task: int,
                         width: int) -> Iterator[FirstActions]:
    """For each of `seeds` in turn, the policy's closed-loop states (`policy_steps`) and, at each, the
    planner's `width` first actions with the state's image and goal image stacked once per action. Lazy: a
    state's actions are proposed only when the caller asks for it, after it has scored the state before."""
    for seed in seeds:
        for step in policy_steps(policy, seed, config, per_task):
            actions = first_actions(policy, step, width)
            images = np.repeat(step.obs["image"][None], len(actions), axis=0)  # (K, H, W, 3)
            goals = np.repeat(step.obs["goal_image"][None], len(actions), axis=0)  # (K, H, W, 3)
            yield FirstActions(step, actions, images, goals)


def evenly_spread(steps: list[ExpertStep], count: int) -> list[ExpertStep]:
    """At most `count` of `steps`, evenly spread from the first to the last, in their order."""
    keep = sorted(set(np.linspace(0, len(steps) - 1, min(count, len(steps))).round().astype(int)))
    return [steps[i] for i in keep]


def episode_steps(policy: VLMPolicy, seed: int, config: Config) -> list[ExpertStep]:
    """Every state of the policy's closed-loop episode on task `seed` (`policy_steps`)."""
    task = generate_task(seed, level=config.env.level, config=0)
    env = AssemblyEnv(task, image_size=config.env.image_size, failure_rate=config.env.failure_rate,
                      max_steps=config.env.max_steps)
    obs, _ = env.reset(seed=0)
    expert, history, steps, done = Expert(task), [], [], False
    while not done:
        state = env.get_state()
        steps.append(ExpertStep({**obs, "colors": list(task.colors), "task": task, "state": state}, list(history),
                                expert.act(state), decision_kind(expert, state)))
        context = Context(obs["goal_image"], obs["image"], list(history), list(task.colors))
        action = policy.propose([context], width=1)[0].actions[0]
        obs, _, terminated, truncated, _ = env.step(action)
        history.append(action)
        done = terminated or truncated
    env.close()
    return steps


def dynamics_counts(step: ExpertStep, actions: list[str], dynamics: Dynamics, sim: SimDynamics) -> Counter:
    """One-step imagination of `actions` at the step's state, against the env's next images."""
    obs, task, state = step.obs, step.obs["task"], step.obs["state"]
    k = len(actions)
    images, goals = np.stack([obs["image"]] * k), np.stack([obs["goal_image"]] * k)  # (K, H, W, 3) each
    imagined = dynamics.imagine(images, actions, states=[state] * k, goal_images=goals)  # (K, H, W, 3)
    after = [next_state(task, state, action) for action in actions]
    truth = sim.render(after)  # (K, H, W, 3)
    accepted = np.array([s != state for s in after])
    drawn = changed(images, imagined)
    psnr = 10 * np.log10(255.0 ** 2 / np.maximum(
        ((imagined.astype(np.float64) - truth) ** 2).reshape(k, -1).mean(1), 1e-10))
    return Counter(accepted=int(accepted.sum()), refused=int((~accepted).sum()),
                   refused_drawn_changed=int((drawn & ~accepted).sum()),
                   accepted_drawn_unchanged=int((~drawn & accepted).sum()),
                   psnr_accepted_sum=float(psnr[accepted].sum()))


def critic_counts(step: ExpertStep, paths: list[ImaginedPath], sim: SimDynamics, critic: Critic,
                  horizon: int) -> Counter:
    """The planner's K `paths` at the step (searched with the true states), valued by the critic on their
    imagined and on their true futures."""
    obs, task, state = step.obs, step.obs["task"], step.obs["state"]
    expert = Expert(task)
    truth = [expert.distance(state) - expert.distance(path.states[-1]) for path in paths]
    k, plans = len(paths), [path.actions for path in paths]
    images, goals = np.stack([obs["image"]] * k), np.stack([obs["goal_image"]] * k)
    estimates = {}
    for name, futures in (("imagined", np.stack([p.images[-1] for p in paths])),
                          ("true", sim.render([p.states[-1] for p in paths]))):
        estimates[name] = critic(images, futures, goals, plans).double().clamp(-horizon, horizon)
        estimates[name] = estimates[name].detach().cpu().numpy()
    counts = Counter()
    for name, values in estimates.items():
        pairs = ranked_pairs(list(values), truth)
        counts[f"pairs_{name}"] += pairs["pairs"]
        counts[f"right_{name}"] += pairs["right"]
    for path, true_value, estimate in zip(paths, truth, estimates["imagined"]):
        if next_state(task, state, path.actions[0]) == state:  # the env refuses the first action
            counts["refused_paths"] += 1
            counts["refused_estimate_sum"] += float(estimate)
            counts["refused_truth_sum"] += true_value
            counts["refused_abs_error_sum"] += abs(float(estimate) - true_value)
    return counts


def continuation_counts(step: ExpertStep, paths: list[ImaginedPath], policy: VLMPolicy, sim: SimDynamics) -> Counter:
    """How the policy reads the imagined images of the `paths` (searched with the true states): at each later
    depth, whether its top proposal at the imagined image is the one at the true image of the same state, after
    the same actions. The reflect prompt reads no future image, so the plans are all the futures give it."""
    imagined, states, at_step = [], [], step_context(step)
    for path in paths:
        for depth in range(1, len(path.actions)):  # the search proposes path.actions[depth] here
            imagined.append(dataclasses.replace(at_step, image=path.images[depth - 1],
                                                history=[*at_step.history, *path.actions[:depth]]))
            states.append(path.states[depth - 1])
    if not imagined:
        return Counter()
    true = [dataclasses.replace(context, image=image) for context, image in zip(imagined, sim.render(states))]
    at_imagined, at_true = (policy.propose(contexts, width=1) for contexts in (imagined, true))
    return Counter(continuations=len(imagined),
                   agree=sum(a.actions[0] == b.actions[0] for a, b in zip(at_imagined, at_true)))


def diagnose_task(seed: int, config: Config, models: dict[str, Any], per_task: int,
                  steps: list[ExpertStep] | None = None, futures: tuple[str, ...] = FUTURES) -> Counter:
    """Every count of the module's diagnostics on task `seed` (`models`: policy, critic, unet and the
    gated dynamics the search imagines with), at `per_task` states of `steps` (by default the policy's
    episode, `episode_steps`), reflecting on each kind of `futures`. The task draws torch's random numbers
    (the diffusion noise) from `seed`, so that its counts are the same whichever process runs it, and after
    whichever tasks."""
    with seeded(seed):
        return _diagnose_steps(seed, config, models, per_task, steps, futures)


def _diagnose_steps(seed: int, config: Config, models: dict[str, Any], per_task: int,
                    steps: list[ExpertStep] | None, futures: tuple[str, ...]) -> Counter:
    from vgmr.agents.value_guided import ValueGuidedAgent, executable  # agents sit above evaluation's helpers

    policy, critic, imagined = models["policy"], models["critic"], models["dynamics"]
    sim = SimDynamics(image_size=config.env.image_size)
    sim.bind(generate_task(seed, level=config.env.level, config=0))
    dynamics_of = {"sim": sim, "diffusion": imagined, PERFECT_GATE: SimGatedDynamics(models["unet"], sim.env)}
    memory_off = dataclasses.replace(config.planner, avoid_refused=False, replay_observed=False, use_trigger=False)
    agents = {(value, kind): ValueGuidedAgent(policy, dynamics_of[kind], dataclasses.replace(memory_off, value=value),
                                              critic=critic)
              for value in VALUES for kind in futures}
    counts, planner = Counter(), config.planner
    for step in evenly_spread(episode_steps(policy, seed, config) if steps is None else steps, per_task):
        obs, context = step.obs, step_context(step)
        proposal = policy.propose([context], width=max(planner.num_paths, planner.beam_width))[0]
        for name in ("unet", "gated"):
            dynamics = models["unet"] if name == "unet" else imagined
            _add(counts, name, dynamics_counts(step, proposal.actions[:planner.num_paths], dynamics, sim))
        for kind in futures:
            # One search a kind of futures, which both values reflect on; the oracle's agent follows the true
            # states, which the critic's counts read as the truth.
            paths = agents["oracle", kind].search(obs, context, proposal)
            if kind == "sim":  # does the reflect prompt read its feedback, on the true futures' plans
                _add(counts, "feedback", feedback_counts(policy, context, [path.actions for path in paths],
                                                         planner.horizon))
            else:  # the critic on these futures and on the true ones: `critic_counts`
                suffix = "" if kind == "diffusion" else f"_{kind}"
                _add(counts, f"critic{suffix}", critic_counts(step, paths, sim, critic, planner.horizon))
                _add(counts, f"plans{suffix}", continuation_counts(step, paths, policy, sim))
            for value in VALUES:
                action = agents[value, kind].reflect_on(obs, context, paths).action
                final, _ = executable(action, proposal.actions[0], obs["colors"])
                _add(counts, f"reflection_{value}_{kind}",
                     reflection_counts(obs["task"], obs["state"], proposal.actions[0], final))
        counts["states"] += 1
    sim.env.close()  # the perfect gate's too: it reads the same env
    return counts


def _add(counts: Counter, prefix: str, counted: Counter) -> None:
    """Add `counted` to the merged `counts`, each key under `prefix`: one flat Counter sums across processes."""
    counts.update({f"{prefix}_{key}": n for key, n in counted.items()})


def _part(counts: Counter, prefix: str) -> Counter:
    """The counts that `_add` put under `prefix`, with their own keys."""
    return Counter({key.removeprefix(f"{prefix}_"): n for key, n in counts.items() if key.startswith(f"{prefix}_")})


def summarize(counts: Counter) -> dict[str, Any]:
    """The metrics of merged `diagnose_task` counts."""
    def share(part: str, whole: str) -> float:
        return counts[part] / counts[whole] if counts[whole] else float("nan")

    result: dict[str, Any] = {"states": counts["states"]}
    for name in ("unet", "gated"):
        result[f"dynamics_{name}"] = {
            "psnr_accepted": share(f"{name}_psnr_accepted_sum", f"{name}_accepted"),
            "refused_drawn_changed": share(f"{name}_refused_drawn_changed", f"{name}_refused"),
            "accepted_drawn_unchanged": share(f"{name}_accepted_drawn_unchanged", f"{name}_accepted"),
            "n_accepted": counts[f"{name}_accepted"], "n_refused": counts[f"{name}_refused"]}
    perfect_gate_asked = f"critic_{PERFECT_GATE}_pairs_true" in counts
    for key in ("critic", *([f"critic_{PERFECT_GATE}"] if perfect_gate_asked else [])):
        result[key] = {
            "ranking_imagined": share(f"{key}_right_imagined", f"{key}_pairs_imagined"),
            "ranking_true": share(f"{key}_right_true", f"{key}_pairs_true"),
            "n_pairs_imagined": counts[f"{key}_pairs_imagined"], "n_pairs_true": counts[f"{key}_pairs_true"],
            "refused_estimate": share(f"{key}_refused_estimate_sum", f"{key}_refused_paths"),
            "refused_truth": share(f"{key}_refused_truth_sum", f"{key}_refused_paths"),
            "refused_abs_error": share(f"{key}_refused_abs_error_sum", f"{key}_refused_paths"),
            "n_refused_paths": counts[f"{key}_refused_paths"]}
    for key in ("plans", *([f"plans_{PERFECT_GATE}"] if perfect_gate_asked else [])):
        result[key] = {"continuations_agree": share(f"{key}_agree", f"{key}_continuations"),
                       "n_continuations": counts[f"{key}_continuations"]}
    if counts["feedback_n_plans"]:
        result["feedback_sensitivity"] = feedback_shares(_part(counts, "feedback"))
    for value in VALUES:
        for futures in (*FUTURES, PERFECT_GATE):
            key = f"reflection_{value}_{futures}"
            if f"{key}_n" not in counts:
                continue
            result[key] = {name: share(f"{key}_{name}", f"{key}_n")
                           for name in ("proposal_optimal", "reflected_optimal", "fixed", "broke")}
    return result


def table(metrics: dict[str, Any]) -> list[str]:
    """`summarize`'s metrics as lines to print."""
    lines = [f"closed-loop states of the post-trained policy: {metrics['states']} (episode memory off)"]
    for name, label in (("unet", "the UNet alone"), ("gated", "behind the validity gate")):
        d = metrics[f"dynamics_{name}"]
        lines.append(f"dynamics one step ahead, {label}: PSNR {d['psnr_accepted']:.1f} dB on {d['n_accepted']} "
                     f"accepted actions; refused drawn as a change {d['refused_drawn_changed']:.1%} of "
                     f"{d['n_refused']}; accepted drawn as no change {d['accepted_drawn_unchanged']:.1%}")
    for key, futures in (("critic", "imagined futures"), (f"critic_{PERFECT_GATE}", "futures behind a perfect gate")):
        if key not in metrics:
            continue
        c = metrics[key]
        lines += [
            f"critic, ranking of the K paths: {futures} {c['ranking_imagined']:.1%} of {c['n_pairs_imagined']} "
            f"pairs, true futures {c['ranking_true']:.1%} of {c['n_pairs_true']}",
            f"critic, paths whose first action is refused ({c['n_refused_paths']}): estimate "
            f"{c['refused_estimate']:+.2f}, truth {c['refused_truth']:+.2f}, mean |error| {c['refused_abs_error']:.2f}"]
    for key, futures in (("plans", "imagined futures"), (f"plans_{PERFECT_GATE}", "futures behind a perfect gate")):
        if key in metrics:
            lines.append(f"search on {futures}, next actions the policy proposes as at the true image: "
                         f"{metrics[key]['continuations_agree']:.1%} of {metrics[key]['n_continuations']}")
    if "feedback_sensitivity" in metrics:
        shares = metrics["feedback_sensitivity"]
        read = ", ".join(f"{key.removeprefix('repeat_at_')} {share:.1%}" for key, share in shares.items()
                         if key.startswith("repeat_at_"))
        lines.append(f"reflect prompt, answers that repeat the plan's first action when the feedback says Δd = "
                     f"{read} (of {shares['n_plans']} plans)")
    lines.append("reflection, memory off, diffusion gated | proposal optimal | reflected optimal | fixed | broken")
    for value in VALUES:
        for futures in (*FUTURES, PERFECT_GATE):
            if f"reflection_{value}_{futures}" not in metrics:
                continue
            r = metrics[f"reflection_{value}_{futures}"]
            lines.append(f"  {value} x {futures:9} | {r['proposal_optimal']:.1%} | {r['reflected_optimal']:.1%} | "
                         f"{r['fixed']:.1%} | {r['broke']:.1%}")
    return lines


_WORKER: dict[str, Any] = {}
"""a diagnostics process's configuration and models, loaded once by `_start`"""


def _load(config: Config, results: str) -> None:
    from vgmr.models.store import CheckpointStore

    store = CheckpointStore(config, results)
    gated = store.load_dynamics(gate=True)
    _WORKER.update(config=config, models={"policy": store.load_policy("posttrain"), "critic": store.load_critic(),
                                          "unet": gated.dynamics, "dynamics": gated})


def _start(parent: int, config: Config, results: str) -> None:
    from vgmr.evaluation.harness import start_worker

    start_worker(parent)
    _load(config, results)


def _diagnose(seed: int, per_task: int, trigger_rows: bool,
              futures: tuple[str, ...]) -> tuple[Counter, list[dict[str, Any]]]:
    """`diagnose_task`'s counts, and with `trigger_rows` the trigger's rows at every state of the same episode."""
    from vgmr.evaluation.trigger_diagnostics import proposal_rows  # it reads this module's episodes

    config, policy = _WORKER["config"], _WORKER["models"]["policy"]
    steps = episode_steps(policy, seed, config)
    counts = diagnose_task(seed, config, _WORKER["models"], per_task, steps, futures)
    return counts, proposal_rows(policy, steps, seed, config) if trigger_rows else []


def closed_loop_diagnostics(config: Config, results: str, seeds: list[int], per_task: int, processes: int = 1,
                            trigger_rows: bool = False,
                            futures: tuple[str, ...] = FUTURES) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """`summarize` of `diagnose_task` on every seed (reflecting on each kind of `futures`), the tasks split
    over `processes` spawned single-threaded processes (the models a `CheckpointStore` of `config` finds under
    `results`); with `trigger_rows`, the trigger's rows (`vgmr.evaluation.trigger_diagnostics.proposal_rows`)
    at every state of the same episodes, which are played once for both (else no rows)."""
    unknown = sorted(set(futures) - {*FUTURES, PERFECT_GATE})
    if unknown:
        raise ValueError(f"futures {unknown}; allowed: {', '.join((*FUTURES, PERFECT_GATE))}")
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    from vgmr.progress import tqdm

    if processes < 1:
        raise ValueError(f"processes={processes}; allowed: >= 1")
    total, rows = Counter(), []
    if processes == 1:  # in this process: no start-up, and it runs inside a notebook's kernel as well
        _load(config, results)
        results_per_task = (_diagnose(seed, per_task, trigger_rows, futures) for seed in seeds)
        for counts, task_rows in tqdm(results_per_task, total=len(seeds), desc="closed-loop diagnostics",
                                      unit="task"):
            total.update(counts)
            rows += task_rows
        return summarize(total), rows
    with ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn"), initializer=_start,
                             initargs=(os.getpid(), config, results)) as pool:
        jobs = [pool.submit(_diagnose, seed, per_task, trigger_rows, futures) for seed in seeds]
        for job in tqdm(jobs, desc="closed-loop diagnostics", unit="task"):
            counts, task_rows = job.result()
            total.update(counts)
            rows += task_rows
    return summarize(total), rows
