"""The agents. No inheritance: each satisfies the ``Agent`` protocol, shared behaviour lives in functions."""

from __future__ import annotations

from dpsac.agents.base import Agent, Probe
from dpsac.agents.sac import SACAgent
from dpsac.agents.td3 import TD3Agent
from dpsac.config import Config
from dpsac.envs import Spaces


def make_agent(cfg: Config, spaces: Spaces) -> Agent:
    if cfg.algo == "td3":
        return TD3Agent(cfg, spaces)
    return SACAgent(cfg, spaces)


__all__ = ["Agent", "Probe", "SACAgent", "TD3Agent", "make_agent"]
