"""Features-extractor throughput: forward + backward cost of the FEB and the baseline encoders.

On one batch of real observations of the hunting world (random actions, the actor's keys only), it
times, side by side in one run, a forward pass, a squared-sum loss and its backward pass of

====================  =====================================================================
method                extractor
====================  =====================================================================
``feb``               :class:`~usvhunt_sb3.extractors.FEBExtractor` (embed 32, dropout 0.1)
``hist``              :class:`~usvhunt_sb3.extractors.HistogramExtractor` (20 x 24, no conv)
``minimap``           :class:`~usvhunt_sb3.extractors.MinimapExtractor`, NHWC image (default)
``minimap_nchw``      the same network with ``channels_last=False``
====================  =====================================================================

The methods are interleaved (one repetition of each in turn) so that the load of a shared machine
falls on all of them alike; the table gives the median CPU time per 1,000 samples and its ratio to
the FEB's, and the last line the speed-up of the NHWC minimap over the NCHW one (the reason for
``channels_last``: oneDNN's CPU convolutions are faster on few-channel images in that order).

Usage::

    python benchmarks/extractor_throughput.py                 # 12v6, 4096 samples, 7 repetitions
    python benchmarks/extractor_throughput.py --quick         # smoke run

Results: a table on stdout and JSON records (``--out``, default ``results/extractor_throughput.json``).
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from usvhunt_sb3.provenance import write_results

METHODS = ("feb", "hist", "minimap", "minimap_nchw")


def observations(scenario: str, samples: int, seed: int, evader_memory: bool) -> dict[str, Any]:
    """A batch of ``samples`` observations of the flattened VecEnv under random actions.

    :param scenario: e.g. ``"12v6"``.
    :param samples: batch size (agent observations).
    :param seed: seed of the layout and the actions.
    :param evader_memory: worlds with ``HuntConfig.evader_memory``.
    :return: ``{"space": the observation space, "obs": {key: float tensor (samples, ...)}}``.
    """
    import torch

    from usvhunt_sb3.vec_env import make_vec_env

    venv = make_vec_env(scenario, n_envs=1, seed=seed, monitor=False, evader_memory=evader_memory)
    rng = np.random.default_rng(seed)
    chunks: dict[str, list[np.ndarray]] = {}
    obs = venv.reset()
    n = 0
    while n < samples:
        for key, value in obs.items():
            chunks.setdefault(key, []).append(np.asarray(value, np.float32))
        n += venv.num_envs
        obs, _, _, _ = venv.step(rng.uniform(-1.0, 1.0, (venv.num_envs, 2)).astype(np.float32))
    space = venv.observation_space
    venv.close()
    batch = {k: torch.as_tensor(np.concatenate(v)[:samples]) for k, v in chunks.items()}
    return {"space": space, "obs": batch}


def build(method: str, space: Any) -> Any:
    """The actor-side extractor of ``method`` (weights seeded, train mode as in a fit).

    :param method: one of :data:`METHODS`.
    :param space: the observation space (a Dict following :mod:`usvhunt_sb3.contract`).
    :return: the extractor.
    :raises ValueError: on an unknown method.
    """
    import torch

    from usvhunt_sb3.extractors import FEBExtractor, HistogramExtractor, MinimapExtractor

    torch.manual_seed(0)
    if method == "feb":
        return FEBExtractor(space, embed_dim=32, dropout=0.1, exclude_critic_keys=True)
    if method == "hist":
        return HistogramExtractor(
            space, n_range=20, n_azimuth=24, range_cell=20.0, conv_channels=(), exclude_critic_keys=True
        )
    if method in ("minimap", "minimap_nchw"):
        return MinimapExtractor(space, channels_last=method == "minimap", exclude_critic_keys=True)
    raise ValueError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")


def _step(extractor: Any, obs: dict[str, Any]) -> Callable[[], None]:
    def run() -> None:
        extractor.zero_grad(set_to_none=True)
        (extractor(obs) ** 2).sum().backward()

    return run


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark.

    :param argv: command-line arguments (default: ``sys.argv[1:]``).
    :return: exit status.
    """
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--scenario", default="12v6", help="scenario NvM (default: %(default)s)")
    parser.add_argument("--samples", type=int, default=4096, help="observations per batch (default: %(default)s)")
    parser.add_argument("--repeats", type=int, default=7, help="timed repetitions per method (default: %(default)s)")
    parser.add_argument("--methods", default=",".join(METHODS), help="comma-separated (default: %(default)s)")
    parser.add_argument("--no-memory", action="store_true", help="worlds without HuntConfig.evader_memory")
    parser.add_argument("--seed", type=int, default=0, help="seed (default: %(default)s)")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads (default: %(default)s)")
    parser.add_argument(
        "--out", type=pathlib.Path, default=pathlib.Path("results/extractor_throughput.json"), help="JSON output path"
    )
    parser.add_argument("--quick", action="store_true", help="tiny smoke run (6v3, 96 samples, 1 repetition)")
    args = parser.parse_args(argv)
    if args.quick:
        args.scenario, args.samples, args.repeats = "6v3", 96, 1
    for name in ("samples", "repeats", "torch_threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or not methods:
        parser.error(f"--methods: unknown {unknown or 'none given'}; valid: {', '.join(METHODS)}")

    import torch

    torch.set_num_threads(args.torch_threads)
    data = observations(args.scenario, args.samples, args.seed, evader_memory=not args.no_memory)
    steps = {m: _step(build(m, data["space"]), data["obs"]) for m in methods}
    for run in steps.values():  # untimed: first-call costs (oneDNN primitive creation)
        run()
    cpu: dict[str, list[float]] = {m: [] for m in methods}
    wall: dict[str, list[float]] = {m: [] for m in methods}
    for _ in range(args.repeats):
        for m, run in steps.items():
            start, cpu_start = time.perf_counter(), time.process_time()
            run()
            wall[m].append(time.perf_counter() - start)
            cpu[m].append(time.process_time() - cpu_start)

    per_k = 1000.0 / args.samples
    records = [
        {
            "method": m,
            "scenario": args.scenario,
            "samples": args.samples,
            "repeats": args.repeats,
            "cpu_ms_per_1k": 1e3 * statistics.median(cpu[m]) * per_k,
            "wall_ms_per_1k": 1e3 * statistics.median(wall[m]) * per_k,
            "cpu_seconds": cpu[m],
        }
        for m in methods
    ]
    base = next((r["cpu_ms_per_1k"] for r in records if r["method"] == "feb"), None)
    print(f"{'method':>14}  {'cpu ms / 1k samples':>20}  {'wall ms / 1k':>12}  {'cpu vs feb':>10}")
    for r in records:
        ratio = f"{r['cpu_ms_per_1k'] / base:.2f}x" if base else ""
        print(f"{r['method']:>14}  {r['cpu_ms_per_1k']:>20.1f}  {r['wall_ms_per_1k']:>12.1f}  {ratio:>10}")
    summary: dict[str, Any] = {}
    by = {r["method"]: r for r in records}
    if "minimap" in by and "minimap_nchw" in by:
        summary["minimap_nhwc_speedup"] = by["minimap_nchw"]["cpu_ms_per_1k"] / by["minimap"]["cpu_ms_per_1k"]
        print(f"minimap: NHWC image (channels_last) x{summary['minimap_nhwc_speedup']:.2f} faster than NCHW (CPU time)")
    write_results(args.out, records=records, summary=summary, config=vars(args) | {"out": str(args.out)})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
