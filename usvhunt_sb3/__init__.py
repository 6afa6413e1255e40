"""usvhunt_sb3: cooperative multi-target hunting by USV fleets with multi-agent RL (DPOMH-PPO)."""

__version__ = "0.1.0"
