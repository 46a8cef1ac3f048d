"""The agents, and the registry of the algorithms they are (``registry``): everything outside ``agents/`` asks
the registry what an algorithm is. No inheritance: each agent satisfies the ``Agent`` protocol, shared behaviour
lives in functions. Importing this package imports no JAX; an agent's module comes with its first agent."""

from __future__ import annotations

from dpsac.agents.base import Agent, Probe
from dpsac.agents.registry import (
    Algorithm,
    PolicyKind,
    algorithm,
    make_agent,
    names,
    register,
    resolve,
    unregister,
    validate,
)

__all__ = [
    "Agent",
    "Algorithm",
    "PolicyKind",
    "Probe",
    "algorithm",
    "make_agent",
    "names",
    "register",
    "resolve",
    "unregister",
    "validate",
]
