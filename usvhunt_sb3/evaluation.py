"""Evaluation of trained and scripted hunting policies on fixed seeds, with confidence intervals.

:func:`evaluate` plays whole episodes on raw :class:`~usvhunt_sb3.envs.usv_hunt.USVHuntEnv` worlds,
one world at a time, at full difficulty (docs/environment.md section 10) and on a fixed list of reset
seeds (:data:`EVAL_SEED_BASE` + k by default; :func:`usvhunt_sb3.train.train` seeds world copy k
with ``seed + k``, and above ``2**20`` when resuming, so these are unused in training as long as
``seed + n_envs <= 10_000``). The N agents of a world are batched into one ``predict`` call per step,
and a recurrent model keeps its RNN state across the steps of an episode.

Metrics (docs/environment.md section 11), one record per episode, and their mean, sample standard
deviation (``ddof=1``) and 95 % confidence interval of the mean over episodes, using Student's
t-distribution with ``n - 1`` degrees of freedom (``mean +- t * std / sqrt(n)``; with a single
episode ``std`` is 0 and the interval NaN), except ``success_rate``, whose interval is Wilson's
score interval (:func:`proportion_interval`, inside [0, 1]; its half-width is the larger side):

=========================  ====================================================================
``success_rate``           fraction of episodes where every evader was captured before T_max
``completion_time_s``      time of the last capture (s), T_max when not completed
``reward_per_step``        mean fleet reward per step
``collisions_per_episode`` USV-USV contacts per episode
``captures_per_episode``   evaders captured per episode
=========================  ====================================================================

Each record also splits its reward per step by term (:data:`REWARD_TERM_KEYS`: capture, guidance,
collision risk, time; fleet means over the active USVs, weighted, summing to ``reward_per_step``),
and ``result["reward_terms"]`` aggregates them: a high reward per step can come from captures or
from USVs that keep apart and shadow evaders without capturing them.

:func:`load_model` loads a checkpoint onto a fleet of any size (the FEB's weights do not depend on
the set capacities), which plain ``DPOMHPPO.load`` refuses because the observation spaces differ.
"""

from __future__ import annotations

import contextlib
import copy
import math
import time
import warnings
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_zip_file

from .config import HuntConfig
from .contract import actor_view
from .envs.usv_hunt import REWARD_TERMS, USVHuntEnv
from .policies.scripted import SCRIPTED_POLICIES, HeuristicPolicy, RandomPolicy, stack_observations

__all__ = [
    "EVAL_SEED_BASE",
    "METRICS",
    "VALIDATION_SEED_BASE",
    "PAIRED_FIELDS",
    "REWARD_TERM_KEYS",
    "HuntEvalCallback",
    "check_disjoint_blocks",
    "confidence_interval",
    "proportion_interval",
    "samples_to_resolve",
    "evaluate",
    "eval_seeds",
    "format_paired",
    "load_model",
    "observes_evader_memory",
    "paired_difference",
    "paired_values",
    "resolve_checkpoint",
    "summarise",
]

#: Evaluation episode k is reset with seed ``EVAL_SEED_BASE + k``.
EVAL_SEED_BASE = 10_000
#: Episode k of the evaluations during training (:class:`HuntEvalCallback`, which picks
#: ``best_model.zip``) is reset with seed ``VALIDATION_SEED_BASE + k``: a validation block apart
#: from the test seeds above (and from docs/results.md's blocks, all under 10**6), so that the
#: checkpoint chosen on it is not scored on the episodes that chose it. Clear of the training
#: worlds' seeds too (``seed + k``, PPO's resume seeds ``seed + 2**20 + steps``, the warm start's
#: from ``2**30``).
VALIDATION_SEED_BASE = 500_000_000
#: The validation seeds of runs saved before there was a validation block (their best score was
#: measured on the test seeds; a resumed run keeps comparing on them).
_LEGACY_VALIDATION_SEED_BASE = EVAL_SEED_BASE
#: Second word of a scripted actor's per-episode seed ``[seed, _ACTOR_STREAM]``.
_ACTOR_STREAM = 1

#: Aggregated metric -> per-episode record key.
METRICS: dict[str, str] = {
    "success_rate": "is_success",
    "completion_time_s": "completion_time_s",
    "reward_per_step": "reward_per_step",
    "collisions_per_episode": "collisions",
    "captures_per_episode": "captures",
}

#: Per-episode record keys of the fleet mean per step of each weighted reward term
#: (``reward_capture_per_step``, ...; :data:`~usvhunt_sb3.envs.usv_hunt.REWARD_TERMS`); they sum to
#: ``reward_per_step`` and say where it comes from.
REWARD_TERM_KEYS: tuple[str, ...] = tuple(f"reward_{term}_per_step" for term in REWARD_TERMS)

#: Per-episode record keys worth pairing between two policies, with their display labels.
PAIRED_FIELDS: tuple[tuple[str, str], ...] = (
    ("is_success", "success"),
    ("completion_time_s", "completion (s)"),
    ("collisions", "collisions"),
    ("reward_per_step", "reward / step"),
)


def format_paired(field: str, diff: Mapping[str, float]) -> str:
    """``mean [low, high]`` of a :func:`paired_difference`, with the decimals its field needs.

    :param field: the record field (``reward_per_step`` is shown to 4 decimals, the others to 2).
    :param diff: the difference, as :func:`paired_difference` returns it.
    :return: e.g. ``"+0.05 [-0.03, +0.13]"``.
    """
    d = 4 if field == "reward_per_step" else 2
    return f"{diff['mean']:+.{d}f} [{diff['ci95_low']:+.{d}f}, {diff['ci95_high']:+.{d}f}]"


# Two-sided 95 % quantiles t_{0.975, df} for df = 1..30; larger df use a Cornish-Fisher expansion.
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip
_Z975 = 1.959963984540054

Policy = BaseAlgorithm | Callable[[Mapping[str, np.ndarray]], np.ndarray] | str | Path


# ---------------------------------------------------------------------------------- statistics
def _t975(df: int) -> float:
    if df <= len(_T975):
        return _T975[df - 1]
    z = _Z975
    return (
        z
        + (z**3 + z) / (4 * df)
        + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * df**3)
    )


def confidence_interval(values: Sequence[float], bounds: tuple[float, float] | None = None) -> dict[str, float]:
    """Mean, sample std and the 95 % Student-t confidence interval of the mean.

    :param values: one value per episode.
    :param bounds: optional ``(low, high)`` to clip the interval to (e.g. ``(0, 1)`` for a rate).
    :return: ``mean``, ``std`` (ddof=1; 0 for one value), ``ci95_low``, ``ci95_high``,
        ``ci95_half_width`` (NaN for one value) and ``n``.
    :raises ValueError: if ``values`` is empty.
    """
    x = np.asarray(values, dtype=np.float64)
    n = int(x.size)
    if n == 0:
        raise ValueError("confidence_interval needs at least one value")
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    half = _t975(n - 1) * std / math.sqrt(n) if n > 1 else math.nan
    low, high = mean - half, mean + half
    if bounds is not None and n > 1:
        low, high = max(low, bounds[0]), min(high, bounds[1])
    return {"mean": mean, "std": std, "ci95_low": low, "ci95_high": high, "ci95_half_width": half, "n": n}


def samples_to_resolve(mean: float, std: float, max_n: int = 1000) -> int | None:
    """How many samples a Student-t 95 % interval needs to exclude zero, if ``mean`` and ``std`` held.

    A projection for planning (how many more training seeds would resolve a gap), not a
    measurement: the next samples' mean and spread will differ from these.

    :param mean: the observed mean (e.g. of the gaps between paired training seeds).
    :param std: the observed sample standard deviation (ddof=1), >= 0.
    :param max_n: the largest sample size to consider, >= 2.
    :return: the smallest ``n >= 2`` with ``t_{0.975, n-1} * std / sqrt(n) < |mean|``; ``None``
        if ``mean`` is zero or no ``n <= max_n`` is enough.
    :raises ValueError: if ``std`` is negative or not finite, ``mean`` is not finite, or ``max_n < 2``.
    """
    if not (math.isfinite(mean) and math.isfinite(std)) or std < 0:
        raise ValueError(f"samples_to_resolve needs a finite mean and a finite std >= 0, got {mean}, {std}")
    if max_n < 2:
        raise ValueError(f"max_n must be >= 2, got {max_n}")
    if mean == 0.0:
        return None
    for n in range(2, max_n + 1):
        if _t975(n - 1) * std / math.sqrt(n) < abs(mean):
            return n
    return None


def proportion_interval(values: Sequence[float]) -> dict[str, float]:
    """Mean, sample std and the 95 % Wilson score interval of a rate of 0/1 outcomes.

    Unlike the Student-t interval, it does not collapse to zero width at 0 or n successes
    (0 of 100 gives [0, 0.037]) and stays inside [0, 1].

    :param values: one 0/1 outcome per episode.
    :return: the keys of :func:`confidence_interval`; ``ci95_half_width`` is the larger distance
        from the mean to an end of the (asymmetric) interval, so that "mean +- half-width" covers it.
    :raises ValueError: if ``values`` is empty or holds anything but 0 and 1.
    """
    x = np.asarray(values, dtype=np.float64)
    n = int(x.size)
    if n == 0:
        raise ValueError("proportion_interval needs at least one value")
    if not np.all((x == 0.0) | (x == 1.0)):
        raise ValueError("proportion_interval needs 0/1 outcomes")
    p = float(x.mean())
    z2 = _Z975**2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    spread = _Z975 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    # At 0 (or n) successes the end is exactly 0 (1); the formula leaves a rounding residue.
    low = 0.0 if p == 0.0 else max(0.0, centre - spread)
    high = 1.0 if p == 1.0 else min(1.0, centre + spread)
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    half = max(p - low, high - p)
    return {"mean": p, "std": std, "ci95_low": low, "ci95_high": high, "ci95_half_width": half, "n": n}


def summarise(records: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, float]]:
    """Aggregate episode records into :data:`METRICS` statistics.

    :param records: per-episode records of :func:`evaluate`.
    :return: ``{metric: confidence_interval(...)}``; the success rate's interval is Wilson's
        (:func:`proportion_interval`).
    """
    out = {}
    for metric, key in METRICS.items():
        values = [float(r[key]) for r in records]
        out[metric] = proportion_interval(values) if metric == "success_rate" else confidence_interval(values)
    return out


def check_disjoint_blocks(records: Sequence[Mapping[str, Any]]) -> None:
    """Refuse two different blocks of one policy, scenario and failure count that share a seed.

    Records are pooled block by block; the same block read twice counts once, but two overlapping
    blocks (a 50-episode and a 100-episode run from one ``--seed-base``) would count the shared
    episodes twice: a biased mean and an interval too narrow.

    :param records: heuristic_oracle records (``method``, ``scenario``, ``failures``, and
        ``episode_records`` (their seeds) or ``eval_seeds`` (``[first, last]``, inclusive)).
    :raises ValueError: naming the policy and the two blocks.
    """
    seen: dict[tuple[str, str, int], set[frozenset[int]]] = {}
    for rec in records:
        episodes = rec.get("episode_records")
        if episodes:
            seeds = frozenset(int(e["seed"]) for e in episodes)
        else:
            bounds = [int(x) for x in rec.get("eval_seeds") or ()]
            seeds = frozenset(range(bounds[0], bounds[-1] + 1)) if bounds else frozenset()
        seen.setdefault((str(rec["method"]), str(rec["scenario"]), int(rec.get("failures", 0))), set()).add(seeds)
    for (method, scenario, failures), blocks in seen.items():
        listed = sorted(blocks, key=lambda block: (min(block, default=0), len(block)))
        for i, first in enumerate(listed):
            for second in listed[i + 1 :]:
                if first & second:
                    raise ValueError(
                        f"{method!r} ({scenario}, failures {failures}) has two overlapping blocks of seeds, "
                        f"{min(first)}..{max(first)} ({len(first)} episodes) and {min(second)}..{max(second)} "
                        f"({len(second)}): their common episodes would count twice; give only one of the files"
                    )


def paired_values(
    baseline: Sequence[Mapping[str, Any]], other: Sequence[Mapping[str, Any]], key: str = "is_success"
) -> list[float]:
    """Per-episode differences ``other - baseline`` of one quantity over the same episodes.

    :param baseline: per-episode records of :func:`evaluate` (``result["records"]``).
    :param other: the other policy's records, on the same seeds in the same order.
    :param key: the record field, e.g. ``is_success``, ``completion_time_s``, ``collisions``.
    :return: one difference per episode.
    :raises ValueError: if the seeds differ or a record lacks ``key``.
    """
    seeds_a, seeds_b = [r["seed"] for r in baseline], [r["seed"] for r in other]
    if seeds_a != seeds_b:
        raise ValueError(
            "the policies played different episodes: pairing needs the same seeds in the same order; "
            f"got {len(seeds_a)} episodes from seed {seeds_a[:1]} and {len(seeds_b)} from seed {seeds_b[:1]}"
        )
    if any(key not in r for r in (*baseline, *other)):
        raise ValueError(f"paired records: a record has no {key!r}; fields: {sorted(baseline[0]) if baseline else []}")
    return [float(b[key]) - float(a[key]) for a, b in zip(baseline, other, strict=True)]


def paired_difference(
    baseline: Sequence[Mapping[str, Any]], other: Sequence[Mapping[str, Any]], key: str = "is_success"
) -> dict[str, float]:
    """Mean difference ``other - baseline`` of one per-episode quantity over the same episodes.

    Two policies played on the same seeds meet the same worlds, so the per-seed difference removes
    the worlds' share of the variance: the interval is usually much narrower than the two
    unpaired intervals suggest (and can be wider, if the policies fail on different worlds). For
    0/1 outcomes the t-interval is a large-sample approximation: it has zero width when every
    difference is the same, so read it with a hundred episodes or more.

    :param baseline: per-episode records of :func:`evaluate` (``result["records"]``).
    :param other: the other policy's records, on the same seeds in the same order.
    :param key: the record field, e.g. ``is_success``, ``completion_time_s``, ``collisions``.
    :return: :func:`confidence_interval` of the differences (Student t, 95 %).
    :raises ValueError: if the seeds differ or a record lacks ``key``.
    """
    return confidence_interval(paired_values(baseline, other, key))


# ---------------------------------------------------------------------------------- loading
def resolve_checkpoint(path: str | Path) -> Path:
    """The zip file a path refers to: the file itself, ``path + ".zip"``, or a run dir's ``model.zip``.

    :param path: a ``.zip`` written by ``model.save`` (the suffix may be omitted), a run directory,
        or ``"pretrained"`` for the shipped policy (as ``train --init-from`` and the demo take it).
    :return: the existing zip file.
    :raises FileNotFoundError: if no checkpoint exists there.
    :raises ValueError: if the file there is not a zip archive (not written by ``model.save``).
    """
    if str(path) == "pretrained":
        from .pretrained import pretrained_path

        return pretrained_path()
    p = Path(path)
    candidates = [p / "model.zip", p / "best_model.zip"] if p.is_dir() else [p, p.with_name(p.name + ".zip")]
    for candidate in candidates:
        if candidate.is_file():
            if not zipfile.is_zipfile(candidate):
                raise ValueError(f"{str(candidate)!r} is not a checkpoint: not a .zip archive written by model.save()")
            return candidate
    raise FileNotFoundError(
        f"checkpoint not found: {str(p)!r} (expected a .zip written by model.save(), e.g. "
        "<run_dir>/model.zip, <run_dir>/best_model.zip or <run_dir>/checkpoints/rl_model_<steps>_steps.zip)"
    )


def observes_evader_memory(space: Any) -> bool:
    """Whether an observation space holds the evader memory set (``HuntConfig.evader_memory``).

    :param space: a model's (or env's) observation space.
    """
    return isinstance(space, spaces.Dict) and "evader_memory" in space.spaces


def _with_memory(config: HuntConfig, memory: bool) -> HuntConfig:
    """``config`` with ``evader_memory`` as a model's observation needs it.

    :raises ValueError: if the model lacks the memory but ``config`` relays sightings or captures into it.
    """
    if memory == config.evader_memory:
        return config
    if not memory and config.share_sightings:
        raise ValueError(
            "share_sightings=true relays sightings into the evader memory, which this model does not observe "
            "(trained without HuntConfig.evader_memory); drop share_sightings or use a model with the memory"
        )
    if not memory and config.share_captures:
        raise ValueError(
            "share_captures=true spreads capture news into the evader memory, which this model does not observe "
            "(trained without HuntConfig.evader_memory); drop share_captures or use a model with the memory"
        )
    return config.replace(evader_memory=memory)


def load_model(
    path: str | Path,
    config: HuntConfig | str | None = None,
    algo_class: type[BaseAlgorithm] | None = None,
    device: str = "auto",
    **overrides: Any,
) -> BaseAlgorithm:
    """Load a saved model to act in the world of ``config``, whatever fleet size it was trained at.

    Uses ``DPOMHPPO.load(path, allow_capacity_change=True, observation_space=...)`` with the
    observation space of ``config``'s world, so a 6v3 model runs on 12v6 (or 48v24).

    :param path: checkpoint zip (see :func:`resolve_checkpoint`).
    :param config: the target world (HuntConfig or scenario name such as ``"12v6"``); None: defaults.
    :param algo_class: class to load with (default :class:`~usvhunt_sb3.algos.DPOMHPPO`).
    :param device: torch device.
    :param overrides: HuntConfig fields applied on top of ``config``.
    :return: the model (no env attached; use :meth:`predict` or :func:`evaluate`).
    :raises FileNotFoundError: if the checkpoint does not exist.
    :raises ValueError: if the observation spaces differ beyond set capacities.
    """
    from .algos import DPOMHPPO

    zip_path = resolve_checkpoint(path)
    cfg = _resolve_config(config, overrides)
    algo_class = algo_class or DPOMHPPO
    # The world must give the observation the model was trained on: with or without the
    # evader memory (HuntConfig.evader_memory), whatever config says.
    try:
        data, _, _ = load_from_zip_file(zip_path, device="cpu", load_data=True)
    except (AssertionError, ValueError, KeyError) as err:  # SB3 asserts a 'data' entry; bad JSON is a ValueError
        raise ValueError(f"{str(zip_path)!r} is not a model saved by model.save(): {err}") from None
    if not data or "policy_class" not in data:
        raise ValueError(f"{str(zip_path)!r} is not a model saved by model.save(): no policy in its 'data'")
    if issubclass(algo_class, DPOMHPPO):
        from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

        saved_policy = data["policy_class"]
        # DPOMHPPO loads any recurrent actor-critic (DPOMHPolicy, or the stock MultiInputLstmPolicy)
        if not (isinstance(saved_policy, type) and issubclass(saved_policy, RecurrentActorCriticPolicy)):
            name = getattr(saved_policy, "__name__", repr(saved_policy))
            raise ValueError(
                f"{str(zip_path)!r} holds a {name} model, not a recurrent one that DPOMH-PPO loads "
                "(DPOMHPolicy or another RecurrentActorCriticPolicy); load it with its own algorithm "
                "class (algo_class=...)"
            )
    saved_space = data.get("observation_space")
    if isinstance(saved_space, spaces.Dict):
        cfg = _with_memory(cfg, observes_evader_memory(saved_space))
    env = USVHuntEnv(cfg)
    space = env.observation_space(env.possible_agents[0])
    env.close()
    if issubclass(algo_class, DPOMHPPO):
        model = algo_class.load(zip_path, env=None, device=device, allow_capacity_change=True, observation_space=space)
    else:
        model = algo_class.load(zip_path, env=None, device=device)
    _warn_on_other_ranges(model, cfg, zip_path)
    return model


def _warn_on_other_ranges(model: BaseAlgorithm, cfg: HuntConfig, path: Path) -> None:
    """A grid encoder (hist, minimap, relational) places set rows in metres with the ranges of its
    training world: in a world with other ``d_comm`` / ``d_obs`` it misplaces every row."""
    from .extractors.histogram import hunt_set_geometry

    encoder = getattr(getattr(getattr(model, "policy", None), "pi_features_extractor", None), "extractor", None)
    geometry = dict(getattr(encoder, "geometry", None) or {})
    for role in ("target", "source"):  # RelationalFEBExtractor keeps its two sets apart
        if getattr(encoder, f"{role}_geometry", None) is not None:
            geometry[getattr(encoder, role)] = getattr(encoder, f"{role}_geometry")
    world = hunt_set_geometry(cfg)
    differ = sorted(k for k, g in geometry.items() if k in world and float(g[2]) != world[k].scale)
    if differ:
        scales = ", ".join(f"{k}: {float(geometry[k][2]):g} m, the world's {world[k].scale:g} m" for k in differ)
        warnings.warn(
            f"{path}: its encoder places the rows of {differ} with its training world's ranges ({scales}); "
            "in this world they land at the wrong distances",
            stacklevel=3,
        )


def _resolve_config(config: HuntConfig | str | None, overrides: Mapping[str, Any]) -> HuntConfig:
    if config is None:
        return HuntConfig.from_dict(dict(overrides))
    if isinstance(config, str):
        return HuntConfig.from_scenario(config, **overrides)
    if isinstance(config, HuntConfig):
        return config.replace(**overrides) if overrides else config
    raise TypeError(f"config must be a HuntConfig, a scenario name like '12v6' or None, got {type(config).__name__}")


def eval_seeds(episodes: int, base: int = EVAL_SEED_BASE) -> list[int]:
    """The default evaluation seeds ``base + k`` for ``k < episodes``.

    :param episodes: number of episodes.
    :param base: first seed.
    """
    return [base + k for k in range(episodes)]


# ---------------------------------------------------------------------------------- evaluation
class _Actor:
    """Uniform step interface over SB3 models and batched scripted callables."""

    def __init__(self, policy: Policy, config: HuntConfig, deterministic: bool, seed: int) -> None:
        self.deterministic = deterministic
        if isinstance(policy, str) and policy in SCRIPTED_POLICIES:
            policy = HeuristicPolicy(config) if policy == "heuristic" else RandomPolicy(seed)
        elif isinstance(policy, str | Path):
            policy = load_model(policy, config)
        self.policy = policy
        self.is_model = isinstance(policy, BaseAlgorithm)
        if not self.is_model and not callable(policy):
            raise TypeError(
                "policy must be an SB3 model, a batched callable obs -> (B, 2) actions, a scripted policy "
                f"name {sorted(SCRIPTED_POLICIES)} or a checkpoint path; got {type(policy).__name__}"
            )
        self.state: Any = None

    def world_config(self, config: HuntConfig) -> HuntConfig:
        """``config`` with the evader memory on if, and only if, the model observes it."""
        if not self.is_model:
            return config
        return _with_memory(config, observes_evader_memory(self.policy.observation_space))

    def check_space(self, env: USVHuntEnv) -> None:
        if not self.is_model:
            return
        space = env.observation_space(env.possible_agents[0])
        if self.policy.observation_space != space:
            from .algos import check_capacity_compatible

            check_capacity_compatible(self.policy.observation_space, space)
            raise ValueError(
                f"the model's observation space is for another fleet size than {env.config.scenario}; "
                "load it with usvhunt_sb3.evaluation.load_model(path, config) to run it on this world"
            )

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; with ``seed``, a random actor's draws are those of that seed alone, so
        that an episode's record does not depend on the episodes played before it."""
        self.state = None
        if not self.is_model and hasattr(self.policy, "reset"):
            self.policy.reset()
        if seed is None:
            return
        if not self.is_model and callable(getattr(self.policy, "seed", None)):
            # a stream of its own: the world's reset draws from default_rng(seed) itself
            self.policy.seed([seed, _ACTOR_STREAM])
        elif self.is_model and not self.deterministic:
            th.manual_seed(seed)  # the sampled actions

    def act(self, obs: dict[str, np.ndarray], episode_start: np.ndarray) -> np.ndarray:
        if self.is_model:
            actions, self.state = self.policy.predict(
                obs, state=self.state, episode_start=episode_start, deterministic=self.deterministic
            )
            return np.asarray(actions)
        # Scripted policies are decentralised: they get the actor's keys only.
        return np.asarray(self.policy(actor_view(obs)))


def _describe(policy: Policy) -> str:
    if isinstance(policy, str | Path):
        return str(policy)
    return type(policy).__name__


def evaluate(
    policy: Policy,
    config: HuntConfig | str | None = None,
    episodes: int = 10,
    seeds: Sequence[int] | None = None,
    deterministic: bool = True,
    difficulty: float = 1.0,
    progress: bool = False,
    **overrides: Any,
) -> dict[str, Any]:
    """Play ``episodes`` full episodes and aggregate the hunting metrics.

    :param policy: an SB3 model (recurrent or not; ``predict`` gets the N agents of a world as one
        batch and keeps the RNN state across steps), a batched callable ``obs -> (B, 2)`` actions
        (given the actor's keys only; its ``reset()`` is called at each episode start), one of
        ``"heuristic"`` / ``"random"``, or a checkpoint path (loaded with :func:`load_model`).
    :param config: the world: a HuntConfig, a scenario name (``"12v6"``) or None (defaults).
    :param episodes: number of episodes, ignored when ``seeds`` is given.
    :param seeds: reset seed of each episode; default :func:`eval_seeds` (``10_000 + k``).
    :param deterministic: use the model's mean action (ignored by scripted policies).
    :param difficulty: curriculum difficulty d of the evaluation worlds; 1 is the real task.
    :param progress: show a tqdm progress bar over episodes.
    :param overrides: HuntConfig fields applied on top of ``config``, e.g. ``max_failures=3,
        failure_interval=15.0`` for the robustness experiment or ``t_max``.
    :return: ``scenario``, ``policy``, ``episodes``, ``seeds``, ``deterministic``, ``difficulty``,
        ``max_failures``, ``failures_uniform``, ``failure_interval``, ``t_max``, ``wall_time_s``,
        ``records`` (one dict per episode: ``seed``, ``is_success``, ``completion_time_s``, ``reward_per_step``,
        ``collisions``, ``captures``, ``failures``, ``episode_steps`` and the :data:`REWARD_TERM_KEYS`),
        ``metrics`` (``{metric: {mean, std, ci95_low, ci95_high, ci95_half_width, n}}`` for
        :data:`METRICS`), ``reward_terms`` (the same statistics for :data:`REWARD_TERM_KEYS`),
        ``ci_method``, and each metric's mean as a flat float (``result["success_rate"]``).
    :raises ValueError: on no episodes, a bad difficulty or config, or a model whose observation
        space belongs to another fleet size.
    :raises FileNotFoundError: if ``policy`` is a path that does not exist.
    """
    cfg = _resolve_config(config, {**overrides, "difficulty": float(difficulty)})
    seed_list = [int(s) for s in (eval_seeds(int(episodes)) if seeds is None else seeds)]
    if not seed_list:
        raise ValueError("evaluate needs at least one episode (episodes >= 1 or a non-empty seeds list)")
    # Loading a checkpoint builds a network, and a sampling model's episodes reseed torch's
    # generator (per-episode records): the caller's stream (e.g. a training run evaluating between
    # rollouts) is restored afterwards.
    # (the CUDA generators only where CUDA is in use: forking them would start it)
    with th.random.fork_rng(devices=range(th.cuda.device_count()) if th.cuda.is_initialized() else []):
        records, cfg, elapsed = _play(policy, cfg, deterministic, seed_list, progress)
    stats = summarise(records)
    result: dict[str, Any] = {
        "scenario": cfg.scenario,
        "policy": _describe(policy),
        "episodes": len(records),
        "seeds": seed_list,
        "deterministic": bool(deterministic),
        "difficulty": cfg.difficulty,
        "max_failures": cfg.max_failures,
        "failures_uniform": cfg.failures_uniform,
        "failure_interval": cfg.failure_interval,
        "t_max": cfg.t_max,
        "evader_memory": cfg.evader_memory,
        "wall_time_s": elapsed,
        "records": records,
        "metrics": stats,
        "reward_terms": {key: confidence_interval([float(r[key]) for r in records]) for key in REWARD_TERM_KEYS},
        "ci_method": "Student t, 95%, sample std (ddof=1); success_rate: Wilson score, 95%",
    }
    result.update({metric: s["mean"] for metric, s in stats.items()})
    return result


def _play(
    policy: Policy, cfg: HuntConfig, deterministic: bool, seed_list: list[int], progress: bool
) -> tuple[list[dict[str, Any]], HuntConfig, float]:
    """The episodes of :func:`evaluate`: their records, the world's config and the wall-clock."""
    actor = _Actor(policy, cfg, deterministic, seed=seed_list[0])
    cfg = actor.world_config(cfg)
    env = USVHuntEnv(cfg)
    actor.check_space(env)
    agents = list(env.possible_agents)
    iterator: Any = seed_list
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(seed_list, desc=f"evaluate {cfg.scenario}", unit="episode")
    start = time.perf_counter()
    records = []
    with contextlib.closing(env):
        for seed in iterator:
            records.append(_run_episode(env, actor, agents, seed))
    return records, cfg, time.perf_counter() - start


def _run_episode(env: USVHuntEnv, actor: _Actor, agents: list[str], seed: int) -> dict[str, Any]:
    observations, _ = env.reset(seed=seed)
    actor.reset(seed)
    episode_start = np.ones(len(agents), dtype=bool)
    while True:
        obs = stack_observations(observations, agents)
        actions = actor.act(obs, episode_start)
        episode_start = np.zeros(len(agents), dtype=bool)
        observations, _, terminations, truncations, infos = env.step({a: actions[i] for i, a in enumerate(agents)})
        if any(terminations.values()) or any(truncations.values()):
            info = infos[agents[0]]
            return {
                "seed": seed,
                "is_success": bool(info["is_success"]),
                "completion_time_s": float(info["completion_time"]),
                "reward_per_step": float(info["reward_per_step"]),
                "collisions": int(info["collisions_total"]),
                "captures": int(info["captures"]),
                "failures": int(info["failures"]),
                "episode_steps": int(info["episode_steps"]),
                **{
                    key: float(info["reward_terms_per_step"][term])
                    for key, term in zip(REWARD_TERM_KEYS, REWARD_TERMS, strict=True)
                },
            }


# ---------------------------------------------------------------------------------- during training
class HuntEvalCallback(BaseCallback):
    """Evaluate the training model on the full-difficulty task every ``eval_freq`` timesteps.

    Runs between rollouts (after the previous update), logs ``eval/success_rate``,
    ``eval/completion_time_s``, ``eval/reward_per_step`` (and ``eval/collisions_per_episode``),
    and saves ``best_model.zip`` when the score (success rate, then shorter completion time, then
    reward per step) improves. ``eval_freq`` counts timesteps over all slots, like ``n_timesteps``.

    The episodes are the same every time, on seeds ``seed_base + k``: by default the validation
    block :data:`VALIDATION_SEED_BASE`, not the test seeds of :func:`evaluate` (``10_000 + k``), so
    that ``best_model.zip`` is not selected on the episodes it is later scored on.

    :param config: the training world's config (its difficulty is replaced by 1).
    :param eval_freq: timesteps between evaluations (> 0).
    :param episodes: episodes per evaluation (> 0).
    :param seed_base: seed of the first evaluation episode (>= 0).
    :param best_model_path: where to save the best model (None: do not save).
    :param deterministic: use the mean action.
    :param verbose: 1 prints each evaluation.
    :param wrap: ``wrap(model, config)`` returns the policy to play, e.g. the model with the rules
        it is trained under (:func:`usvhunt_sb3.train.train` passes the ``action_guard`` and
        ``action_handover`` of the run, so that ``eval/*`` and ``best_model.zip`` are of the fleet it
        trains); it gets a shallow copy of the model, whose ``predict`` it may wrap. None: the model.
    """

    def __init__(
        self,
        config: HuntConfig,
        eval_freq: int,
        episodes: int = 5,
        best_model_path: str | Path | None = None,
        deterministic: bool = True,
        verbose: int = 0,
        seed_base: int = VALIDATION_SEED_BASE,
        wrap: Callable[[BaseAlgorithm, HuntConfig], Any] | None = None,
    ) -> None:
        super().__init__(verbose)
        if eval_freq <= 0:
            raise ValueError(f"eval_freq={eval_freq} must be > 0 (timesteps between evaluations)")
        if episodes < 1:
            raise ValueError(f"episodes={episodes} must be >= 1")
        if seed_base < 0:
            raise ValueError(f"seed_base={seed_base} must be >= 0 (seed of the first evaluation episode)")
        self.seed_base = int(seed_base)
        self.config = config.replace(difficulty=1.0)
        self.eval_freq = int(eval_freq)
        self.episodes = int(episodes)
        self.best_model_path = None if best_model_path is None else Path(best_model_path)
        self.deterministic = deterministic
        self.best_score: tuple[float, float, float] | None = None
        self.last_eval_step = 0
        self.last_result: dict[str, Any] | None = None
        self.wrap = wrap
        self._restored = False  # load_state_dict() was called: its cadence stands

    @staticmethod
    def score(result: Mapping[str, Any]) -> tuple[float, float, float]:
        """Order of evaluation results: higher success rate, then faster, then more reward.

        :param result: an :func:`evaluate` result.
        """
        return (result["success_rate"], -result["completion_time_s"], result["reward_per_step"])

    def _on_training_start(self) -> None:
        # A restored state keeps its cadence (the evaluations of an uninterrupted run, and one an
        # interrupt cut short is played again); a run that did not evaluate before starts the cadence
        # at its step counter, not at 0.
        if not self._restored:
            self.last_eval_step = max(self.last_eval_step, self.num_timesteps - self.num_timesteps % self.eval_freq)

    def _on_rollout_start(self) -> None:
        if self.num_timesteps - self.last_eval_step >= self.eval_freq:
            self.run_evaluation()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self.num_timesteps > self.last_eval_step:
            self.run_evaluation()
            self.logger.dump(self.num_timesteps)

    def run_evaluation(self) -> dict[str, Any]:
        """Evaluate now, log, and save the best model.

        :return: the :func:`evaluate` result.
        """
        # A shallow copy shares the weights; a wrapper's predict goes on it, not on the trained model.
        player = self.model if self.wrap is None else self.wrap(copy.copy(self.model), self.config)
        result = evaluate(
            player, self.config, seeds=eval_seeds(self.episodes, self.seed_base), deterministic=self.deterministic
        )
        self.last_eval_step = self.num_timesteps
        self.last_result = result
        for metric in ("success_rate", "completion_time_s", "reward_per_step", "collisions_per_episode"):
            self.logger.record(f"eval/{metric}", result[metric])
        score = self.score(result)
        if self.best_score is None or score > self.best_score:
            self.best_score = score
            if self.best_model_path is not None:
                self.model.save(self.best_model_path)
        if self.verbose >= 1:
            print(
                f"eval at {self.num_timesteps} steps: success {result['success_rate']:.2f}, "
                f"completion {result['completion_time_s']:.1f} s, reward/step {result['reward_per_step']:.4f}"
            )
        return result

    def state_dict(self) -> dict[str, Any]:
        """Serialisable state for checkpoints (best score, cadence and the seeds it was scored on)."""
        return {
            "best_score": None if self.best_score is None else list(self.best_score),
            "last_eval_step": self.last_eval_step,
            "seed_base": self.seed_base,
            "episodes": self.episodes,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` output.

        :param state: a saved state.
        """
        best = state.get("best_score")
        self.best_score = None if best is None else tuple(float(v) for v in best)  # type: ignore[assignment]
        self.last_eval_step = int(state.get("last_eval_step", 0))
        self._restored = True
        if "episodes" in state:
            self.episodes = int(state["episodes"])
        if "seed_base" in state:
            self.seed_base = int(state["seed_base"])
        elif best is not None:
            # Saved before the validation block: its best score is on the test seeds, and a new
            # score is only comparable to it on the same episodes.
            self.seed_base = _LEGACY_VALIDATION_SEED_BASE
