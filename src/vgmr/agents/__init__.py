"""Agents behind one interface, `act(obs, history) -> (action, info)`: baselines and ours."""

from vgmr.agents.base import Agent, RandomAgent
from vgmr.agents.bc import BCAgent

__all__ = ["Agent", "BCAgent", "RandomAgent"]
