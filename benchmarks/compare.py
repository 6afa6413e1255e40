"""Compare DPOMH-PPO with its baselines (IL, histogram, minimap, heuristic, random): train, evaluate, report.

Usage::

    python benchmarks/compare.py --methods dpomh,il,hist,minimap          # `make compare` (quick preset)
    python benchmarks/compare.py --preset smoke --out /tmp/cmp_smoke        # seconds per method
    python benchmarks/compare.py --preset paper --experiment all --workers 4
    python benchmarks/compare.py --help                                     # presets, methods, fields

The logic lives in :mod:`usvhunt_sb3.compare` (its docstring describes methods, experiments, the
output folder and resuming); this script is its command line.
"""

from __future__ import annotations

import sys

from usvhunt_sb3.compare import main

if __name__ == "__main__":
    sys.exit(main())
