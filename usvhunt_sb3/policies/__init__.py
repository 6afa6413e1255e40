"""Scripted policies (``random``, ``heuristic``): yardsticks and test oracles."""

from .scripted import SCRIPTED_POLICIES, HeuristicPolicy, RandomPolicy, stack_observations

__all__ = ["HeuristicPolicy", "RandomPolicy", "SCRIPTED_POLICIES", "stack_observations"]
