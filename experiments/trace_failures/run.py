"""Probe: where do BC's closed-loop episodes go wrong, step by step?

Runs greedy BC (the policy's top proposal) on the 100 tuning tasks (configuration 0, 50 steps)
and writes every step: the decision kind, the action, the expert's action, the action's
one-step advantage (1 = on an optimal plan, 0 = no progress or invalid, -1 = a step back), and
the distance to the goal. Then it prints, over the failed episodes, the first step that was
not optimal: its kind, what the action did, and whether the episode ever got back to the
distance it had there.

    python experiments/trace_failures/run.py [--policy NAME] [--checkpoint DIR]
"""

import argparse
import csv
from collections import Counter
from pathlib import Path

from vgmr.config import load_config
from vgmr.env import AssemblyEnv, Expert, generate_task
from vgmr.env.actions import parse_action
from vgmr.evaluation.accuracy import decision_kind
from vgmr.evaluation.harness import one_step_advantage
from vgmr.models import Context, VLMPolicy
from vgmr.seeds import load_seeds

OUT = Path("results/default/probes/trace_failures")
POLICIES = {"pretrain": "results/default/checkpoints/pretrain/best",
            "tower_stage": "results/default/checkpoints/probe_tower_stage/best"}
FIELDS = ["task_seed", "step", "kind", "held", "distance", "action", "expert", "advantage", "valid", "verb",
          "expert_verb"]


def trace(policy: VLMPolicy, seed: int, env_config) -> list[dict]:
    task = generate_task(seed, level=env_config.level, config=0)
    env = AssemblyEnv(task, config=env_config)
    obs, _ = env.reset(seed=0)
    expert, history, rows, done = Expert(task), [], [], False
    while not done:
        state = env.get_state()
        context = Context(obs["goal_image"], obs["image"], list(history), list(task.colors))
        action = policy.propose([context], width=1)[0].actions[0]
        wanted = expert.act(state)
        obs, _, terminated, truncated, info = env.step(action)
        rows.append({"task_seed": seed, "step": len(history), "kind": decision_kind(expert, state),
                     "held": state.held or "", "distance": expert.distance(state), "action": action,
                     "expert": wanted, "advantage": one_step_advantage(task, expert, state, action),
                     "valid": int(info["valid"]), "verb": _verb(action, task.colors),
                     "expert_verb": _verb(wanted, task.colors)})
        history.append(action)
        done = terminated or truncated
    rows.append({"task_seed": seed, "step": len(history), "kind": "end", "distance": expert.distance(env.get_state())})
    env.close()
    return rows


def _verb(action: str, colors) -> str:
    try:
        return parse_action(action, colors).verb
    except ValueError:
        return "malformed"


def summarise(rows: list[dict]) -> None:
    episodes: dict[int, list[dict]] = {}
    for row in rows:
        episodes.setdefault(int(row["task_seed"]), []).append(row)
    failed = {seed: steps for seed, steps in episodes.items() if int(steps[-1]["distance"]) > 0}
    print(f"{len(episodes) - len(failed)} / {len(episodes)} solved")
    for kind in ("unblock", "pick"):
        starts = [seed for seed, steps in episodes.items() if steps[0]["kind"] == kind]
        print(f"  starting with a {kind} decision: {sum(s not in failed for s in starts)} / {len(starts)} solved")
    first_kind, first_what, recovered, start_d, error_d = Counter(), Counter(), 0, [], []
    for steps in failed.values():
        decisions = steps[:-1]
        first = next((s for s in decisions if int(s["advantage"]) < 1), None)
        if first is None:
            continue
        first_kind[first["kind"]] += 1
        what = ("invalid" if not int(first["valid"]) else
                "step back" if int(first["advantage"]) < 0 else "no progress")
        first_what[f'{first["kind"]}: {first["verb"]} (expert {first["expert_verb"]}), {what}'] += 1
        later = [int(s["distance"]) for s in steps if int(s["step"]) > int(first["step"])]
        recovered += any(d < int(first["distance"]) for d in later)
        start_d.append(int(decisions[0]["distance"]))
        error_d.append(int(first["distance"]))
    n = len(failed)
    print(f"failed: {n}; first non-optimal step by kind: {dict(first_kind)}")
    for what, count in first_what.most_common():
        print(f"  {count:3d}  {what}")
    print(f"failed episodes that later got closer than at their first error: {recovered} / {n}")
    print(f"distance at start / at first error (median): {sorted(start_d)[n // 2]} / {sorted(error_d)[n // 2]}")
    after_refused = Counter(cur["verb"] for prev, cur in zip(rows, rows[1:])
                            if prev["task_seed"] == cur["task_seed"] and prev["verb"] == "insert"
                            and not int(prev["valid"]) and cur["kind"] == "held")
    print("the action right after a refused insert:", dict(after_refused))
    all_steps = [s for steps in episodes.values() for s in steps[:-1]]
    by_kind = Counter(s["kind"] for s in all_steps)
    optimal = Counter(s["kind"] for s in all_steps if int(s["advantage"]) == 1)
    print("optimal share of closed-loop steps by kind:",
          {kind: f"{optimal[kind]}/{by_kind[kind]}" for kind in by_kind})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="tower_stage",
                        help=f"names the output CSV; {sorted(POLICIES)} need no --checkpoint")
    parser.add_argument("--checkpoint", default="", help="the pre-trained policy's directory")
    args = parser.parse_args()
    cfg = load_config("default")
    out = OUT / f"{args.policy}.csv"
    if not out.exists():
        policy = VLMPolicy.from_pretrained(args.checkpoint or POLICIES[args.policy], config=cfg.vlm)
        OUT.mkdir(parents=True, exist_ok=True)
        rows = [row for seed in load_seeds("seeds/tuning.txt") for row in trace(policy, seed, cfg.env)]
        with out.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, FIELDS)
            writer.writeheader()
            writer.writerows(rows)
    with out.open(newline="") as handle:
        summarise(list(csv.DictReader(handle)))


if __name__ == "__main__":
    main()
