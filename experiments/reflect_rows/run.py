"""Probe: do the reflect rows let the prompt ignore its feedback?

Counts, over the reflect rows of a rollouts folder, how often the plan's first action is the
answer, overall, per Δd and per path (path k starts with the policy's (k+1)-th proposal). A
prompt trained on rows where the first action is nearly always the answer can learn to repeat
it whatever Δd says.

    python experiments/reflect_rows/run.py [ROLLOUTS_DIR]   (default: results/default/data/rollouts)
"""

import sys

from vgmr.data.io import read_dataset

rollouts = sys.argv[1] if len(sys.argv) > 1 else "results/default/data/rollouts"
rows = read_dataset(f"{rollouts}/reflect", "reflect", columns=["plan", "delta_d", "answer", "path"], as_pandas=True)
rows["first_is_answer"] = [list(plan)[0] == answer for plan, answer in zip(rows["plan"], rows["answer"])]
print(f"{len(rows)} reflect rows; the plan's first action is the answer in {rows['first_is_answer'].mean():.1%}")
for key in ("delta_d", "path"):
    print(rows.groupby(key).agg(rows=("answer", "size"), share=("delta_d", lambda d: len(d) / len(rows)),
                                first_is_answer=("first_is_answer", "mean"), mean_delta_d=("delta_d", "mean")).round(3))
