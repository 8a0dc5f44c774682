"""Planner: reflection over imagined futures and multi-path aggregated decoding."""

from vgmr.planner.decoding import AggregatedLogitsProcessor, aggregate, decode_aggregated

__all__ = ["AggregatedLogitsProcessor", "aggregate", "decode_aggregated"]
