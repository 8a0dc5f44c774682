"""The `vgmr` command line (also `python -m vgmr`).

A problem the person running it can fix (a file that cannot be read or written: corrupt,
missing, a directory, a read-only folder, a full disk; a value that does not fit) ends the
command with one line that names the path or the value and what to do, never a traceback.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vgmr.errors import InputError, in_one_line, read_json


def play(args: argparse.Namespace) -> int:
    """Roll the expert out on one task; write its frames and an animated GIF."""
    from PIL import Image

    from vgmr.env import AssemblyEnv, Expert, generate_task

    task = generate_task(args.seed, level=args.level, config=args.config)
    env = AssemblyEnv(task, image_size=args.image_size, failure_rate=args.failure_rate)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "task.json").write_text(task.to_json())
    obs, info = env.reset(seed=args.seed)
    Image.fromarray(obs["goal_image"]).save(out / "goal.png")
    frames, expert = [obs["image"]], Expert(task)
    print(f"task seed {args.seed} ({args.level}, config {args.config}): "
          f"{len(task.pieces)} pieces, distance {info['distance']}")
    done = False
    while not done:
        action = expert.act(env.get_state())
        obs, _, terminated, truncated, info = env.step(action)
        frames.append(obs["image"])
        note = " (failed)" if info["failed"] else ""
        print(f"step {info['steps']:2d}: {action:<16} distance {info['distance']}{note}")
        done = terminated or truncated
    for step, frame in enumerate(frames):
        Image.fromarray(frame).save(out / f"frame_{step:03d}.png")
    scale = max(1, 256 // args.image_size)
    images = [Image.fromarray(f).resize((f.shape[1] * scale, f.shape[0] * scale), Image.NEAREST) for f in frames]
    images[0].save(out / "episode.gif", save_all=True, append_images=images[1:], duration=400, loop=0)
    print(f"{'solved' if env.is_success() else 'not solved'} in {info['steps']} steps; frames and episode.gif in {out}")
    env.close()
    return 0


def gallery(args: argparse.Namespace) -> int:
    """Goal, start, piece in hand (lying) and halfway frames of a few tasks, for the README."""
    import numpy as np
    from PIL import Image

    from vgmr.env import AssemblyEnv, Expert, generate_task

    rows = []
    for seed in args.seeds:
        env = AssemblyEnv(generate_task(seed), image_size=args.image_size)
        obs, _ = env.reset(seed=0)
        plan = Expert(env.task).plan(env.get_state())
        frames = [obs["goal_image"], obs["image"]]
        lying = next((i for i, a in enumerate(plan) if a.startswith("reorient")), 0)
        for stop in (lying, len(plan) // 2):
            env.reset(seed=0)
            for action in plan[:stop]:
                obs, *_ = env.step(action)
            frames.append(obs["image"])
        rows.append(np.concatenate(frames, axis=1))
        env.close()
    grid = np.concatenate(rows, axis=0)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(grid).resize((grid.shape[1] * 2, grid.shape[0] * 2), Image.NEAREST).save(args.out)
    print(f"columns: goal, start, a lying piece in hand, halfway; rows: task seeds {args.seeds} -> {args.out}")
    return 0


def collect(args: argparse.Namespace) -> int:
    """Collect the expert demonstrations, or the rollouts of the pre-trained policy, of `--scale`."""
    from vgmr.training.pipeline import Pipeline

    config = _load_config(args)
    if args.what == "rollouts":
        return _run_stages(config, args.results, ["rollouts"])
    pipeline = Pipeline(config, args.results)
    out = pipeline.data_dir("demos")
    try:
        manifest = pipeline.collect_demos(max_shards=args.max_shards)
    except ValueError as error:
        raise SystemExit(f"vgmr collect: {error}") from None
    if manifest is None:
        print(f"stopped after {args.max_shards} new shards; run the same command again to resume ({out})")
        return 0
    rows = ", ".join(f"{kind} {count}" for kind, count in manifest["rows"].items())
    print(f"{out}: {config.data.n_train_tasks} tasks x {config.data.n_configs} configurations; rows: {rows}")
    return 0


def _load_config(args: argparse.Namespace):
    from vgmr.config import load_config, parse_override

    try:
        return load_config(args.scale, **dict(parse_override(item) for item in args.set))
    except ValueError as error:
        raise SystemExit(f"vgmr {args.command}: {error}") from None


def _run_stages(config, results: str, stages: list[str]) -> int:
    """Run pipeline stages; a missing or mismatched input stops with the file and the problem.
    When every stage was up to date, nothing is written (a read-only results folder is fine)."""
    from vgmr.data import DataError
    from vgmr.provenance import host, measured
    from vgmr.training.pipeline import Pipeline

    pipeline = Pipeline(config, results)
    before = _stage_outputs(pipeline.root)
    print(f"[{config.scale}] on {host()}", flush=True)
    for stage in stages:
        print(f"[{config.scale}] stage {stage}", flush=True)
        try:
            with measured() as took:
                pipeline.run(stage)
        except (DataError, FileNotFoundError) as error:
            raise SystemExit(f"vgmr: stage {stage} cannot start: {error}") from None
        print(f"[{config.scale}] stage {stage}: {took}", flush=True)
    record = pipeline.root / "training.json"
    if _stage_outputs(pipeline.root) != before or _recorded_config(record) != config.to_dict():
        record = pipeline.write_record()
    print(f"stage records in {record}")
    return 0


def _stage_outputs(root: Path) -> dict[str, tuple[int, int]]:
    """(mtime, size) of every file that `Pipeline.write_record` summarises: a stage that did
    anything changed one of them."""
    files = [*root.glob("data/*/manifest.json"), *root.glob("checkpoints/*/done.json"),
             *root.glob("checkpoints/*/state/progress.json")]
    return {str(f): (f.stat().st_mtime_ns, f.stat().st_size) for f in files}


def _recorded_config(record: Path) -> dict | None:
    """The config that `record` (training.json) was written with; None when it is missing or unreadable."""
    try:
        data = read_json(record, "") if record.exists() else None
    except InputError:
        return None
    return data.get("config") if isinstance(data, dict) else None


def train(args: argparse.Namespace) -> int:
    """Make the named training stages (or all of them, in order) up to date."""
    from vgmr.training.pipeline import STAGES

    stages = list(STAGES) if args.stage == "all" else [args.stage]
    return _run_stages(_load_config(args), args.results, stages)


def reproduce(args: argparse.Namespace) -> int:
    """Data, training, evaluation and every figure of --scale in the run folder --run, each step skipped when
    up to date."""
    from vgmr.reproduce import reproduce as run_everything
    from vgmr.reproduce import run_folder

    try:
        run_folder(args.results, args.scale, args.run_name)  # a bad name stops before any training
    except ValueError as error:
        raise SystemExit(f"vgmr reproduce: {error}") from None
    run_everything(args.scale, args.results, args.run_name)
    return 0


def figures(args: argparse.Namespace) -> int:
    """Every figure notebook: evaluates the episodes it misses (from the trained or shipped models), then plots."""
    from vgmr import notebooks

    notebooks.run(list(notebooks.FIGURES), args.scale, args.results, run_missing=not args.no_eval)
    return 0


def notebook(args: argparse.Namespace) -> int:
    """One notebook, with parameters changed by `-p key value`; the executed copy goes to results/<scale>/notebooks/."""
    from vgmr import notebooks

    try:
        parameters = notebooks.typed_parameters(args.name, args.parameter)
        (executed,) = notebooks.run([args.name], args.scale, args.results, parameters=parameters)
    except (ValueError, FileNotFoundError) as error:
        raise SystemExit(f"vgmr notebook: {error}") from None
    print(f"executed notebook in {executed}")
    return 0


def bench(args: argparse.Namespace) -> int:
    """The speed and memory benchmarks; each prints its figures."""
    from vgmr.bench import SUITES, run_suites

    try:
        run_suites(args.suites or SUITES)
    except ValueError as error:
        raise SystemExit(f"vgmr bench: {error}") from None
    return 0


def status(args: argparse.Namespace) -> int:
    """Whether each model and each episode file of --scale matches the code and config; 1 when anything is stale."""
    from vgmr.evaluation.status import report
    from vgmr.models.store import CheckpointStore

    config = _load_config(args)
    text, current = report(CheckpointStore(config, args.results), Path(args.results) / config.scale / "episodes")
    print(text)
    return 0 if current else 1


def ship(args: argparse.Namespace) -> int:
    """Copy finished trained models into checkpoints/<scale>/, the models a fresh clone runs from."""
    from vgmr.models.store import CheckpointStore
    from vgmr.training.pipeline import MODEL_STAGES

    store = CheckpointStore(_load_config(args), args.results)
    for stage in MODEL_STAGES if args.stage == "all" else [args.stage]:
        try:
            print(f"shipped {stage} to {store.ship(stage)}")
        except FileNotFoundError as error:
            raise SystemExit(f"vgmr ship: {error}") from None
    return 0


def evaluate(args: argparse.Namespace) -> int:
    """Run one method on the listed task seeds; rows go to --out (finished episodes are skipped)."""
    from functools import partial

    from accelerate import PartialState

    from vgmr.agents.catalogue import agent_record, build_agent
    from vgmr.evaluation.episode_files import merge_parts
    from vgmr.evaluation.harness import evaluate as run_evaluation
    from vgmr.seeds import load_seeds
    from vgmr.training.pipeline import Pipeline

    config = _load_config(args)
    if args.configs < 1:
        raise SystemExit(f"vgmr eval: --configs {args.configs}; allowed: >= 1 (configurations 0..N-1 of each task)")
    pipeline = Pipeline(config, args.results)
    state = PartialState()  # under `accelerate launch`, each process takes every n-th episode
    if state.num_processes > 1 and args.processes > 1:
        raise SystemExit(f"vgmr eval: --processes {args.processes} under accelerate launch; allowed: 1 "
                         f"(each of its {state.num_processes} processes is already one share)")
    out = Path(args.out)
    shared = state.num_processes > 1  # its processes share `out`: the main one merges their parts, before and after
    try:
        if shared and state.is_main_process:
            merge_parts(out)  # what an interrupted run left
        state.wait_for_everyone()
        agent = (args.method, args.dynamics, pipeline.store)
        run_evaluation(partial(build_agent, *agent, seed=config.seed), args.method, args.dynamics,
                       load_seeds(args.task_seeds), args.configs, out, config.env,
                       shard=(state.process_index, state.num_processes), processes=args.processes,
                       make_record=partial(agent_record, *agent, seed=config.seed))
        state.wait_for_everyone()
        if shared and state.is_main_process:
            merge_parts(out)
    except ValueError as error:
        raise SystemExit(f"vgmr eval: {error}") from None
    print(f"episodes of {args.method}/{args.dynamics} in {out}")
    return 0


def validate(args: argparse.Namespace) -> int:
    """Validation metrics of every trained model; written to <results>/<scale>/validation.json (read back
    when that file holds the metrics of the same models and settings)."""
    import json

    from vgmr.evaluation import trigger_diagnostics
    from vgmr.evaluation.imagination import table
    from vgmr.evaluation.validation import write_validation
    from vgmr.seeds import load_seeds
    from vgmr.training.pipeline import Pipeline

    metrics, out = write_validation(Pipeline(_load_config(args), args.results), load_seeds(args.task_seeds),
                                    args.limit, args.per_task, args.processes)
    print("\n".join(table(metrics["closed_loop"])))
    print("\n".join(trigger_diagnostics.table(metrics["trigger_closed_loop"])))
    print(json.dumps({k: v for k, v in metrics.items() if k not in ("closed_loop", "trigger_closed_loop")}, indent=2))
    print(f"written to {out}")
    return 0


def summary(args: argparse.Namespace) -> int:
    """Summarise every episode CSV of the scale (summary.csv, summary.json) and print it beside the paper;
    with --markdown, print the summary.csv already written as a Markdown table (rewrites nothing)."""
    import pandas as pd

    from vgmr.evaluation.experiments import PAPER, summarize_episodes
    from vgmr.evaluation.summary import markdown_table
    from vgmr.training.pipeline import Pipeline

    if args.markdown:
        path = Path(args.results) / args.scale / "summary.csv"
        if not path.is_file():
            raise SystemExit(f"vgmr summary: no {path}; run `vgmr summary --scale {args.scale}` first")
        table = pd.read_csv(path)
    else:
        table = summarize_episodes(Pipeline(_load_config(args), args.results))
    print(markdown_table(table, PAPER))
    return 0


def compare(args: argparse.Namespace) -> int:
    """Pair two episode CSVs by task and print both success rates and the exact McNemar p, then, for each
    run that reflected, what its revisions of the proposal did on those episodes."""
    from vgmr.evaluation.experiments import read_episodes
    from vgmr.evaluation.summary import counted_pairs, revision_counts, shared_episodes

    for path in (args.first, args.second):
        if not Path(path).is_file():
            raise SystemExit(f"vgmr compare: no episode file {path}")
    try:
        shared = shared_episodes(read_episodes(Path(args.first)), read_episodes(Path(args.second)))
    except ValueError as error:
        raise SystemExit(f"vgmr compare: {error}") from None
    labels = distinct_labels(Path(args.first), Path(args.second))
    print(counted_pairs(*shared).describe(*labels))
    for label, episodes in zip(labels, shared):
        if episodes["reflections"].sum():
            print(revision_counts(episodes).describe(label))
    return 0


def threshold(args: argparse.Namespace) -> int:
    """The trigger threshold the stated rule chooses from episode files of ours at several thresholds."""
    from vgmr.evaluation.threshold import choose_threshold_from_files

    for path in (*args.runs, args.always_reflect):
        if not Path(path).is_file():
            raise SystemExit(f"vgmr threshold: no episode file {path}")
    try:
        choice = choose_threshold_from_files(args.runs, args.always_reflect)
    except ValueError as error:
        raise SystemExit(f"vgmr threshold: {error}") from None
    print(choice.table.to_string(index=False))
    print(f"rule: {choice.rule}")
    print(f"chosen threshold: {choice.threshold}")
    return 0


def distinct_labels(first: Path, second: Path) -> tuple[str, str]:
    """The two files' names without suffix, with as many parent folders as tell them apart
    (two runs of one method in different results folders share a file name)."""
    parts = [first.with_suffix("").parts, second.with_suffix("").parts]
    for depth in range(1, max(map(len, parts)) + 1):
        labels = tuple("/".join(p[-depth:]) for p in parts)
        if labels[0] != labels[1]:
            break
    return labels


def build_parser() -> argparse.ArgumentParser:
    from vgmr.agents.catalogue import METHODS

    parser = argparse.ArgumentParser(prog="vgmr", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    p = commands.add_parser("play", help="roll the expert out on one task and save frames + GIF")
    p.add_argument("--seed", type=int, required=True, help="task seed")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--level", default="hard", choices=["medium", "hard"])
    p.add_argument("--config", type=int, default=0, help="initial configuration index")
    p.add_argument("--image-size", type=int, default=96)
    p.add_argument("--failure-rate", type=float, default=0.0)
    p.set_defaults(run=play)
    p = commands.add_parser("gallery", help="a grid of sample frames (figures/env_samples.png)")
    p.add_argument("--seeds", type=int, nargs="+", default=[3, 11, 5])
    p.add_argument("--image-size", type=int, default=96)
    p.add_argument("--out", default="figures/env_samples.png")
    p.set_defaults(run=gallery)
    p = commands.add_parser("collect", help="collect datasets under results/<scale>/data/ (resumes)")
    p.add_argument("--scale", default="default", help="configuration preset: smoke, default or paper")
    p.add_argument("--what", default="demos", choices=["demos", "rollouts"],
                   help="expert demonstrations, or post-training rollouts of the pre-trained policy")
    p.add_argument("--set", action="append", default=[], metavar="SECTION__FIELD=VALUE",
                   help="configuration override, repeatable (e.g. data__n_train_tasks=20)")
    p.add_argument("--results", default="results", help="results root; data go to <results>/<scale>/data/")
    p.add_argument("--max-shards", type=int, default=None, help="stop after this many new shards (resume later)")
    p.set_defaults(run=collect)
    p = commands.add_parser("train", help="make training stages up to date under results/<scale>/ (resumes)")
    p.add_argument("stage",
                   help="demos, vision, pretrain, rollouts, posttrain, reflectvlm, critic, trigger, dynamics, "
                        "validity, gate_perception or all")
    _common(p)
    p.set_defaults(run=train)
    p = commands.add_parser("reproduce", help="data, training, evaluation and every figure in a run folder of "
                            "their own, <results>/<scale>/runs/<run>/<scale>/ (each step resumes)")
    p.add_argument("--scale", default="default", help="configuration preset: smoke, default or paper")
    p.add_argument("--results", default="results",
                   help="results root: the run folder goes under <results>/<scale>/runs/, and the committed episodes "
                        "it is compared with are <results>/<scale>/episodes/")
    p.add_argument("--run", dest="run_name", default=None,
                   help="the run folder's name (default: today's UTC date, so that a rerun the same day resumes)")
    p.set_defaults(run=reproduce)
    p = commands.add_parser("figures", help="every figure notebook: evaluate what is missing, then plot")
    p.add_argument("--scale", default="default", help="configuration preset: smoke, default or paper")
    p.add_argument("--results", default="results", help="results root (<results>/<scale>/...)")
    p.add_argument("--no-eval", action="store_true", help="evaluate nothing: plot the episodes already run")
    p.set_defaults(run=figures)
    p = commands.add_parser("notebook", help="run one notebook, e.g. vgmr notebook fig3_success_rates -p eval_tasks 20")
    p.add_argument("name", help="pipeline, fig3_success_rates, fig4a_inference_time, fig4b_aggregation_ablation, "
                   "fig4c_advantage_hist, fig2b_early_exit or explore_planner")
    p.add_argument("-p", "--parameter", nargs=2, action="append", default=[], metavar=("KEY", "VALUE"),
                   help="a parameter of the notebook's parameters cell, repeatable")
    p.add_argument("--scale", default="default", help="configuration preset: smoke, default or paper")
    p.add_argument("--results", default="results", help="results root (<results>/<scale>/...)")
    p.set_defaults(run=notebook)
    p = commands.add_parser("bench", help="speed and memory benchmarks (make bench)")
    p.add_argument("suites", nargs="*", help="env, models, planner, training (default: all)")
    p.set_defaults(run=bench)
    p = commands.add_parser("status", help="which models and episode files of a scale are current (exit 1: stale)")
    _common(p)
    p.set_defaults(run=status)
    p = commands.add_parser("ship",
                            help="copy finished trained models into checkpoints/<scale>/ (what a clone runs from)")
    p.add_argument("stage", help="vision, pretrain, posttrain, reflectvlm, critic, trigger, dynamics, validity, "
                   "gate_perception or all")
    _common(p)
    p.set_defaults(run=ship)
    p = commands.add_parser("eval", help="evaluate a method on task seeds; one CSV row per episode (resumes)")
    p.add_argument("--method", required=True, choices=list(METHODS), metavar="METHOD",
                   help="; ".join(f"{spec.name}: {spec.summary}" for spec in METHODS.values()))
    p.add_argument("--dynamics", default="none", help="sim or diffusion, for methods that imagine")
    p.add_argument("--task-seeds", default="eval", help="seed file (or train / eval for seeds/<name>.txt)")
    p.add_argument("--configs", type=int, default=1, help="initial configurations 0..N-1 per task (paper: 5)")
    p.add_argument("--out", required=True, help="episode CSV to append to")
    p.add_argument("--processes", type=int, default=1,
                   help="CPU processes of one thread each to split the episodes over (one a core; 1 on a GPU)")
    _common(p)
    p.set_defaults(run=evaluate)
    p = commands.add_parser("validate", help="validation metrics of every trained model (validation.json; read "
                                             "back when it holds those of the same models and settings)")
    p.add_argument("--task-seeds", default="seeds/heldout.txt",
                   help="held-out train-distribution task seeds for the policies' proposal accuracy")
    p.add_argument("--limit", type=int, default=256, help="validation rows per model at most")
    p.add_argument("--per-task", type=int, default=7,
                   help="closed-loop states per held-out task for the imagination diagnostics (30 tasks: 210)")
    p.add_argument("--processes", type=int, default=1,
                   help="CPU processes of one thread each to split the closed-loop diagnostics over (one a core)")
    _common(p)
    p.set_defaults(run=validate)
    p = commands.add_parser("summary", help="summarise results/<scale>/episodes/*.csv into summary.csv; print it "
                            "beside the paper's numbers")
    _common(p)
    p.add_argument("--markdown", action="store_true",
                   help="print results/<scale>/summary.csv as a Markdown table beside the paper (summarises nothing)")
    p.set_defaults(run=summary)
    p = commands.add_parser("compare", help="two episode CSVs on the same tasks: success of each and the exact "
                            "McNemar p of their difference; for a run that reflected, the revisions of its proposal "
                            "that fixed and that broke a step, and the steps toward the goal they gained")
    p.add_argument("first", help="episode CSV")
    p.add_argument("second", help="episode CSV")
    p.set_defaults(run=compare)
    p = commands.add_parser("threshold", help="the trigger threshold that the stated rule chooses: the lowest reflect "
                            "rate within 3 points of reflecting on every step, on the same tasks")
    p.add_argument("runs", nargs="+", help="episode CSVs of ours, one per trigger.threshold (read from its .run.json)")
    p.add_argument("--always-reflect", required=True, help="episode CSV of ours_always_reflect on the same tasks")
    p.set_defaults(run=threshold)
    return parser


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scale", default="default", help="configuration preset: smoke, default or paper")
    p.add_argument("--set", action="append", default=[], metavar="SECTION__FIELD=VALUE",
                   help="configuration override, repeatable (e.g. planner__num_paths=8)")
    p.add_argument("--results", default="results", help="results root (<results>/<scale>/...)")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return in_one_line(f"vgmr {args.command}", lambda: args.run(args))
