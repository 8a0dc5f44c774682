"""Agents behind one interface, `act(obs, history) -> (action, info)`: baselines and ours."""

from vgmr.agents.base import Agent, RandomAgent

__all__ = ["Agent", "RandomAgent"]
