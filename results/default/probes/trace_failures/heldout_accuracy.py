"""Proposal accuracy on the held-out expert states (as `vgmr validate`) of the scratch
pre-trainings of session 10, whose checkpoints live outside the repository.

    python results/default/probes/trace_failures/heldout_accuracy.py CHECKPOINT_DIR ...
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
