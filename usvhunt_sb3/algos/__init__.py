"""Training algorithms of usvhunt_sb3."""

from usvhunt_sb3.algos.dpomh import DPOMHPPO, DPOMHPolicy, check_capacity_compatible

__all__ = ["DPOMHPPO", "DPOMHPolicy", "check_capacity_compatible"]
