"""DPOMH-PPO (Xia et al., 2023): recurrent PPO with a centralised critic and FEB set encoders."""

from usvhunt_sb3.algos.dpomh.dpomh import DPOMHPPO, check_capacity_compatible
from usvhunt_sb3.algos.dpomh.policies import RNN_TYPES, DPOMHPolicy, PreRNNEncoder

__all__ = ["DPOMHPPO", "RNN_TYPES", "DPOMHPolicy", "PreRNNEncoder", "check_capacity_compatible"]
