"""Proposal accuracy on the held-out expert states (as `vgmr validate`) of policy checkpoints
given by path (the scratch pre-trainings of 2026-12-16 lived outside the repository); its
output for them is `results/default/probes/trace_failures/heldout_accuracy.log`.

    python experiments/trace_failures/heldout_accuracy.py CHECKPOINT_DIR ...
"""

import json
import sys

from vgmr.config import load_config
from vgmr.evaluation.accuracy import proposal_accuracy
from vgmr.models import VLMPolicy
from vgmr.seeds import load_seeds

cfg = load_config("default")
for path in sys.argv[1:]:
    metrics = proposal_accuracy(VLMPolicy.from_pretrained(path, config=cfg.vlm), load_seeds("heldout"), 1,
                                cfg.env.level, cfg.env.image_size)
    print(path, json.dumps({name: round(value, 3) for name, value in metrics.items()}))
