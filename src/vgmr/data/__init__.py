"""Datasets: expert demonstrations, post-training rollouts (Algorithm 1), critic and dynamics data.

Parquet shards with PNG images (`vgmr.data.schema` documents every column); collection is
sharded and resumable (`vgmr.data.shards`).
"""

from vgmr.data.demos import DEMO_KINDS, collect_demos
from vgmr.data.io import DataError, ImageDataset, decode_image, encode_image, read_dataset, write_shard
from vgmr.data.rollouts import ROLLOUT_KINDS, collect_rollouts
from vgmr.data.schema import KINDS, columns, describe, schema
from vgmr.data.shards import check_params, load_manifest

__all__ = [
    "DEMO_KINDS", "collect_demos", "DataError", "ImageDataset", "decode_image", "encode_image", "read_dataset",
    "write_shard", "ROLLOUT_KINDS", "collect_rollouts", "KINDS", "columns", "describe", "schema",
    "check_params", "load_manifest",
]
