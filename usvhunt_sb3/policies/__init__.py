"""Scripted policies (``random``, ``heuristic``): yardsticks and test oracles."""

from .scripted import (
    SCRIPTED_POLICIES,
    HeuristicPolicy,
    RandomPolicy,
    parse_heuristic_spec,
    parse_policy_specs,
    stack_observations,
)

__all__ = [
    "HeuristicPolicy",
    "RandomPolicy",
    "SCRIPTED_POLICIES",
    "parse_heuristic_spec",
    "parse_policy_specs",
    "stack_observations",
]
