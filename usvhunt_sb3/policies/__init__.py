"""Scripted policies (``random``, ``heuristic``): yardsticks and test oracles; a separation guard; a hunt handover."""

from .guard import add_separation_guard, guard_actions
from .handover import add_hunt_handover
from .scripted import (
    SCRIPTED_POLICIES,
    HeuristicPolicy,
    RandomPolicy,
    parse_heuristic_spec,
    parse_policy_specs,
    separation_push,
    stack_observations,
)

__all__ = [
    "add_hunt_handover",
    "add_separation_guard",
    "guard_actions",
    "HeuristicPolicy",
    "RandomPolicy",
    "SCRIPTED_POLICIES",
    "parse_heuristic_spec",
    "parse_policy_specs",
    "separation_push",
    "stack_observations",
]
