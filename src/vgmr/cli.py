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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.run(args)
