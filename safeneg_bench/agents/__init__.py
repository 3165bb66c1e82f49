"""The public agent API: the :class:`Agent` protocol, budgets and the registry.

Importing this package imports no torch; the torch helpers live in ``safeneg_bench.agents.nn``.
"""

from safeneg_bench.agents.protocol import PROFILES, Agent, Budget, budget_for
from safeneg_bench.agents.registry import AgentEntry, UnknownAgentError, list_agents, resolve_agent

__all__ = [
    "PROFILES",
    "Agent",
    "Budget",
    "budget_for",
    "AgentEntry",
    "UnknownAgentError",
    "list_agents",
    "resolve_agent",
]
