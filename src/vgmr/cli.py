"""The `vgmr` command line (also `python -m vgmr`)."""

from __future__ import annotations

import argparse
from pathlib import Path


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
    print(f"task seed {args.seed} ({args.level}, config {args.config}): {len(task.pieces)} pieces, distance {info['distance']}")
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
    """Collect the expert demonstrations (or, later, the policy rollouts) of `--scale`."""
    from vgmr.config import load_config
    from vgmr.data import collect_demos
    from vgmr.seeds import load_seeds

    try:
        config = load_config(args.scale, **dict(_override(item) for item in args.set))
    except ValueError as error:
        raise SystemExit(f"vgmr collect: {error}") from None
    data, env = config.data, config.env
    root = Path(args.results) / config.scale
    if args.what == "rollouts":
        checkpoint = root / "checkpoints" / "pretrain"
        if not checkpoint.is_dir():
            raise SystemExit(f"vgmr collect --what rollouts: no pre-trained policy at {checkpoint}; "
                             "pre-train the VLM on the demos first")
        raise SystemExit(f"vgmr collect --what rollouts: found {checkpoint}, but loading a policy checkpoint for "
                         "rollouts is not wired yet (it lands with the training stage)")
    seeds = load_seeds("train")
    if data.n_train_tasks > len(seeds):
        raise SystemExit(f"data.n_train_tasks={data.n_train_tasks}; allowed: at most {len(seeds)}, "
                         "the seeds in seeds/train.txt")
    out = root / "data" / "demos"
    manifest = collect_demos(
        seeds[:data.n_train_tasks], data.n_configs, out, level=env.level, image_size=env.image_size,
        history_len=data.history_len, horizon=data.horizon, shard_size=data.shard_size,
        failure_rate=data.demo_failure_rate, branch_rate=data.branch_rate,
        branch_failure_rate=data.branch_failure_rate, max_steps=env.max_steps, seed=config.seed,
        max_shards=args.max_shards,
    )
    if manifest is None:
        print(f"stopped after {args.max_shards} new shards; run the same command again to resume ({out})")
        return 0
    rows = ", ".join(f"{kind} {count}" for kind, count in manifest["rows"].items())
    print(f"{out}: {data.n_train_tasks} tasks x {data.n_configs} configurations; rows: {rows}")
    return 0


def _override(item: str) -> tuple[str, object]:
    """`section__field=value` (or section.field=value); the value as JSON when it parses, else text."""
    import json

    key, sep, value = item.partition("=")
    if not sep:
        raise SystemExit(f"--set {item!r}; allowed: section__field=value, e.g. data__n_train_tasks=20")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def build_parser() -> argparse.ArgumentParser:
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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)
