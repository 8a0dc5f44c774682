"""Render (goal, current) image pairs with dense per-colour labels, for a vision-tower probe.

    python experiments/vision_tower/render_labels.py train|heldout N_TASKS N_CONFIGS STATES OUT.npz
"""

import sys
import time

import numpy as np

from vgmr.env.actions import COLORS, parse_action
from vgmr.env.expert import Expert
from vgmr.env.rules import State, transition
from vgmr.env.scene import Scene
from vgmr.env.task import generate_task
from vgmr.seeds import load_seeds

PLACE = {"absent": 0, "inserted": 1, "upright": 2, "lying": 3, "held": 4}
C = {c: i for i, c in enumerate(COLORS)}


def sample(seeds, configs, states_per, rng, size=96):
    G, I, anc, place, block = [], [], [], [], []
    for seed in seeds:
        for config in range(configs):
            task = generate_task(int(seed), "hard", config)
            scene = Scene(task, size)
            ex = Expert(task)
            state = State.initial(task)
            traj = [state]
            # expert with 25% random valid actions, like the demos
            for _ in range(40):
                if rng.random() < 0.25:
                    a = str(
                        rng.choice(
                            [f"{v} {c}" for v in ("pick up", "put down", "reorient", "insert") for c in task.colors]
                        )
                    )
                else:
                    a = ex.act(state)
                    if a == "done":
                        break
                new, err = transition(task, state, parse_action(a, task.colors))
                if err is None:
                    state = new
                    traj.append(state)
            goal = scene.render(State(tuple((c, "inserted") for c in task.colors), None), camera="board")
            A = np.zeros((10, 10), np.float32)
            M = np.zeros((10, 10), np.float32)
            for c in task.colors:
                for d in task.colors:
                    if c != d:
                        M[C[c], C[d]] = 1
                        A[C[c], C[d]] = c in task.ancestors[d]
            for k in rng.choice(len(traj), size=min(states_per, len(traj)), replace=False):
                s = traj[k]
                P = np.zeros(10, np.int64)
                B = np.full(10, -1.0, np.float32)
                bl = set(ex.blockers(s))
                for c, p in s.placements:
                    P[C[c]] = PLACE["held"] if s.held == c else PLACE[p]
                    B[C[c]] = c in bl
                G.append(goal)
                I.append(scene.render(s))
                anc.append(np.stack([A, M]))
                place.append(P)
                block.append(B)
            scene.close()
    return dict(goal=np.stack(G), image=np.stack(I), anc=np.stack(anc), place=np.stack(place), block=np.stack(block))


if __name__ == "__main__":
    which, n, configs, per, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    seeds = load_seeds(which)[:n]
    t = time.time()
    d = sample(seeds, configs, per, np.random.default_rng(0 if which == "train" else 1))
    np.savez_compressed(out, **d)
    print(which, len(d["goal"]), "samples", round(time.time() - t, 1), "s")
