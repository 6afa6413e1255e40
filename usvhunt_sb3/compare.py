"""Method comparison of Xia et al. (2023): train every method the same way, evaluate it the same way.

Command line (``benchmarks/compare.py`` is a thin wrapper around :func:`main`)::

    python benchmarks/compare.py [--preset quick] [--methods dpomh,il,hist,minimap,heuristic,random]
        [--experiment training|scaling|generalization|robustness|all] [--out results/<timestamp>]
        [--scenarios 12v6] [--timesteps N] [--seeds 0,1,2] [--episodes 20] [--t-max 400] ...
        [--workers K] [--guard R [--guard-horizon T] [--guard-sparse R:T:K]] [--dry-run]

Methods (one trainer, one environment, one part swapped; see :data:`METHODS`):

=============  ====================================================================================
``dpomh``      DPOMH-PPO: FEB actor, centralised critic (reads the ``global_*`` keys)
``il``         independent learners: the same actor, a critic that reads only local observations
``hist``       the actor's FEB replaced by a range-azimuth histogram (20 x 24 cells of 20 m x 15 deg)
``minimap``    the actor's FEB replaced by an egocentric minimap (21 x 21 pixels of 40 m)
``heuristic``  the scripted hunter of :mod:`usvhunt_sb3.policies.scripted` (no training)
``random``     uniform random actions (no training)
=============  ====================================================================================

Ablations (the paper's Table 4; ``--methods dpomh,ablations`` runs them all, none is in the default
list): ``dpomh_nocmp`` / ``dpomh_nocap`` drop the FEB's max / average pooling, ``dpomh_dropout`` adds
dropout 0.1 on its row embeddings (``dpomh`` has none), ``dpomh_half`` / ``dpomh_double`` halve /
double its width (32). The curriculum's part: the same command with
``--hyperparams curriculum.schedule=linear curriculum.start=0 curriculum.ramp_fraction=0.5``
(presets without a curriculum) in another ``--out``.

Extensions (not in the default list either): ``dpomh_relational``, the FEB with friend-evader
relation columns on the evader rows (:class:`~usvhunt_sb3.extractors.RelationalFEBExtractor`).

``hist`` and ``minimap`` swap the features extractor of both encoders; the critic still reads the
global state (through the extractor's internal FEB), so the only difference to ``dpomh`` is the
encoding of the local sets.

Experiments (``--experiment``, ``all`` runs them in this order and reuses trained models):

==================  ===============================================================================
``training``        train on each of ``scenarios``; learning curves (Fig. 14) and final scores
``scaling``         train on each of ``scaling_scenarios``; scores against fleet size (Fig. 15)
``generalization``  models trained on ``base_scenario`` evaluated unchanged on
                    ``generalization_scenarios`` (Fig. 16), via :func:`~usvhunt_sb3.evaluation.load_model`
``robustness``      ``base_scenario`` with one USV failing every ``failure_interval`` s, 0 ..
                    ``max_failures`` failures: completion time and efficiency (Tables 5 and 6)
==================  ===============================================================================

Evaluation is the same for every method: the episode seeds ``eval_seed_base + k`` (k < episodes),
deterministic actions, full difficulty (d = 1), the same world parameters (``t_max``,
``--env-kwargs``). Statistics are over all episodes of all training seeds (mean, sample std and the
95 % Student-t interval of the mean, :func:`~usvhunt_sb3.evaluation.confidence_interval`; the success
rate's is Wilson's, :func:`~usvhunt_sb3.evaluation.proportion_interval`); the
standard deviation of the per-seed means is reported as ``<metric>_seed_std``, and :func:`seed_gaps`
gives the first trained method's gap over each other method paired by training seed, with its
95 % interval over seeds (``gaps`` in ``results.json``, a table in ``results.md``). Robustness efficiency
is ``reward_per_step(k failures) / reward_per_step(0 failures)`` of the same method (ratio of the
pooled means); it is undefined (null) when the no-failure reward per step is not positive.

Output folder (``--out``, default ``results/<timestamp>``):

======================================================  ===================================================
``results.json``                                        settings, command, versions, per-seed ``records``,
                                                        aggregated ``summary``, ``failed`` runs, ``stats``
``records.csv`` / ``summary.csv``                       the same records / summary rows as CSV
``curves.csv``                                          training curves read from TensorBoard
``results.md``                                          the Markdown tables (also printed at the end)
``plots/*.png``                                         training curves, scaling, generalisation, robustness
``runs/<method>/usv_hunt-NvM_<seed>/``                  the training run (:func:`usvhunt_sb3.train.train`:
                                                        ``config.yml``, ``model.zip``, ``checkpoints/``,
                                                        ``tb/``) + ``compare_train.json``, ``error*.txt``
``records/<method>/<train>_seed<s>__<eval>_f<k>.json``  one evaluation (its episodes included)
``compare.log``                                         the log of every invocation
======================================================  ===================================================

Separation guard (``--guard R``): every *trained* method's actions pass through the separation guard
of :mod:`usvhunt_sb3.policies.guard` (the heuristic's push away from friends closer than R m, from
the USV's own observation; not learned), the same for every method: every encoder reads the same set
observation, so the guard sees what the policy sees. The scripted methods run unchanged (the
heuristic has its own separation term). Guarded evaluations go to their own files
(``records/...__<eval>_f<k>_guard<R>.json``, ``results_guard<R>.{json,md}``,
``records_guard<R>.csv``, ``summary_guard<R>.csv``, ``plots_guard<R>/``), so one ``--out`` holds the
plain and the guarded results of the same trained models: run the command twice, with and without
``--guard``; the second reuses every training. ``--guard-horizon T`` counts each friend at the
closest it would come within T s at its present relative velocity (suffix ``_guard<R>h<T>``).
``--guard-sparse R:T:K`` switches a USV that sees fewer than K friends to the guard of R m with a
T s look-ahead (suffix e.g. ``_guard150_below11_guard50h10``; docs/results.md, section 32: with
``--guard 150 --guard-sparse 50:10:11`` the shipped 12v6 policy keeps the 150 m guard's whole-fleet
results and gains +0.08 success with 6 of 12 USVs failing). K counts friends in view, not a share
of the fleet: 11 keeps the 150 m guard's results at 24v12 and 48v24 too, 23 at 24v12 does not
(section 35).

Resume: every finished training and evaluation is saved as it ends; running the same command with
the same ``--out`` skips those whose recorded settings match (a changed ``--timesteps`` continues
training from the last checkpoint and redoes the evaluations). A run that fails is logged, its
traceback written to its run folder, and the others go on; the exit status is then 1.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime as _dt
import json
import logging
import math
import os
import shlex
import sys
import time
import traceback
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .config import HuntConfig, parse_scenario, refuse_owned_overrides
from .evaluation import EVAL_SEED_BASE, METRICS, confidence_interval, eval_seeds, evaluate, load_model, summarise
from .policies.guard import (
    SparseGuard,
    add_separation_guard,
    check_horizon,
    check_sparse,
    guard_label,
    parse_sparse_guard,
)
from .provenance import run_metadata
from .train import _interrupt as _raise_interrupt  # the training CLI's SIGTERM handler
from .train import check_device, check_model_builds, recorded_teacher, resolve_hyperparams, run_dir_for, train
from .zoo import merge_hyperparams, parse_overrides, to_plain, validate_hyperparams

__all__ = [
    "ABLATIONS",
    "EXTENSIONS",
    "EXPERIMENTS",
    "METHODS",
    "PRESETS",
    "ComparisonResult",
    "EvalSpec",
    "GAP_METRICS",
    "Job",
    "Method",
    "Preset",
    "Settings",
    "build_settings",
    "main",
    "plan_jobs",
    "run_comparison",
    "seed_gaps",
]

log = logging.getLogger("usvhunt_sb3.compare")


# ---------------------------------------------------------------------------------- registries
@dataclass(frozen=True)
class Method:
    """A compared method.

    :param algo: training algorithm (a :data:`usvhunt_sb3.train.ALGOS` name), None for a scripted policy.
    :param policy: scripted policy name for :func:`~usvhunt_sb3.evaluation.evaluate` (when ``algo`` is None).
    :param description: one line for the tables.
    """

    algo: str | None
    policy: str | None = None
    description: str = ""

    @property
    def trained(self) -> bool:
        """Whether the method is trained (else it is evaluated directly)."""
        return self.algo is not None


#: Method name -> how to get its policy.
METHODS: dict[str, Method] = {
    "dpomh": Method("dpomh", description="DPOMH-PPO: FEB actor, centralised critic"),
    "il": Method("il", description="independent learners: FEB actor, local critic"),
    "hist": Method("hist", description="range-azimuth histogram encoder (20x24 @ 20 m)"),
    "minimap": Method("minimap", description="egocentric minimap encoder (21x21 @ 40 m)"),
    "heuristic": Method(None, "heuristic", description="scripted decentralised hunter"),
    "random": Method(None, "random", description="uniform random actions"),
    # Ablations of the FEB (the paper's Table 4); not in the default method list.
    "dpomh_nocmp": Method("dpomh_nocmp", description="dpomh without column-wise max pooling (CMP)"),
    "dpomh_nocap": Method("dpomh_nocap", description="dpomh without column-wise average pooling (CAP)"),
    "dpomh_dropout": Method("dpomh_dropout", description="dpomh with dropout 0.1 on the FEB row embeddings"),
    "dpomh_half": Method("dpomh_half", description="dpomh with half the FEB width (16)"),
    "dpomh_double": Method("dpomh_double", description="dpomh with double the FEB width (64)"),
    # Extensions beyond the paper; not in the default method list either.
    "dpomh_relational": Method("dpomh_relational", description="dpomh with friend-evader relation columns"),
}
#: The ablation methods (``--methods dpomh,ablations`` adds them all after ``dpomh``).
ABLATIONS: tuple[str, ...] = ("dpomh_nocmp", "dpomh_nocap", "dpomh_dropout", "dpomh_half", "dpomh_double")

#: Experiments in the order ``--experiment all`` runs them.
EXPERIMENTS: tuple[str, ...] = ("training", "scaling", "generalization", "robustness")

#: The paper's training scenarios, "6, 8, 10, ..., 24 USVs (targets: half)". The paper calls them 9 cases
#: but the list has 10; all 10 are run (``--scenarios`` picks fewer).
PAPER_SCENARIOS: tuple[str, ...] = tuple(f"{2 * m}v{m}" for m in range(3, 13))


@dataclass(frozen=True)
class Preset:
    """Sizes of a comparison; every field can be overridden on the command line.

    :param description: one line for ``--help``.
    :param scenarios: training experiment scenarios (``NvM``).
    :param scaling_scenarios: scaling experiment scenarios.
    :param base_scenario: the scenario of the generalisation and robustness models.
    :param generalization_scenarios: where the ``base_scenario`` models are evaluated.
    :param max_failures: robustness: up to this many node failures (0 .. max_failures are evaluated).
    :param failure_interval: robustness: seconds between failures.
    :param timesteps: training timesteps over all VecEnv slots; None: the YAML's per scenario.
    :param seeds: training seeds.
    :param episodes: evaluation episodes per model and condition.
    :param t_max: episode time limit (s) of training and evaluation; None: the env default (400 s).
    :param hyperparams: hyperparameter overrides of the preset (under ``--hyperparams``).
    :param env_kwargs: HuntConfig overrides of the preset's training and evaluation worlds (under
        ``--env-kwargs``, which are merged over them).
    """

    description: str
    scenarios: tuple[str, ...]
    scaling_scenarios: tuple[str, ...]
    base_scenario: str
    generalization_scenarios: tuple[str, ...]
    max_failures: int
    failure_interval: float
    timesteps: int | None
    seeds: tuple[int, ...]
    episodes: int
    t_max: float | None
    hyperparams: Mapping[str, Any] = field(default_factory=dict)
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)


#: Preset name -> sizes. ``quick`` is budgeted from a measured run of ``make compare`` on 2 shared cores
#: (1 torch thread, another training job beside it): at 20 rollouts of 4 x 128 x 12 = 6144 timesteps,
#: training took dpomh 81 s, il 73 s, hist 75 s, minimap about 420 s (its CNN dominates), evaluation
#: about 20 s per method. 48 rollouts per method bring the four methods to about 30 minutes there.
PRESETS: dict[str, Preset] = {
    "smoke": Preset(
        description="seconds per method: tiny networks, 3v1, 30 s episodes (tests)",
        scenarios=("3v1",),
        scaling_scenarios=("3v1", "4v2"),
        base_scenario="3v1",
        generalization_scenarios=("6v2",),
        max_failures=1,
        failure_interval=10.0,
        timesteps=192,
        seeds=(0,),
        episodes=2,
        t_max=30.0,
        hyperparams={
            "n_envs": 1,
            "n_steps": 16,
            "batch_size": 16,
            "n_epochs": 1,
            "policy_kwargs": {"lstm_hidden_size": 16, "pre_rnn_arch": [32]},
        },
    ),
    "quick": Preset(
        description="12v6, 294912 timesteps per method, 1 seed, 20 episodes: ~30 min for 4 methods on 2 cores",
        scenarios=("12v6",),
        scaling_scenarios=("6v3", "12v6", "18v9"),
        base_scenario="12v6",
        generalization_scenarios=("24v12", "36v18", "48v24"),
        max_failures=6,
        failure_interval=15.0,
        timesteps=48 * 6144,
        seeds=(0,),
        episodes=20,
        t_max=None,
    ),
    # Every trained method starts from the same kind of warm start (behaviour cloning of the heuristic
    # plus a DAgger round, usvhunt_sb3.imitation) and fine-tunes with PPO + the behaviour-cloning term:
    # the recipe of zoo_configs/dpomh_tuned.yml at a smaller budget. From scratch nothing captures at
    # the quick budget, so only this protocol tells the encoders apart on hunting. Measured on 2 shared
    # cores: dpomh, il and hist about 5 min per seed; minimap's CNN makes it about ten times dearer.
    "paper": Preset(
        description="the paper's protocol: scenarios 6v3..24v12, 3 seeds, 6e6 timesteps, 50 episodes",
        scenarios=PAPER_SCENARIOS,
        scaling_scenarios=PAPER_SCENARIOS,
        base_scenario="12v6",
        generalization_scenarios=("24v12", "36v18", "48v24"),
        max_failures=6,
        failure_interval=15.0,
        timesteps=6_000_000,  # the paper: "6 million training steps" per run (it used 5 seeds)
        seeds=(0, 1, 2),
        episodes=50,
        t_max=None,
    ),
}
# Every trained method starts from the same kind of warm start (behaviour cloning of the heuristic
# plus a DAgger round, usvhunt_sb3.imitation) and fine-tunes with PPO + the behaviour-cloning term:
# the recipe of zoo_configs/dpomh_tuned.yml at a smaller budget. From scratch nothing captures at
# the quick budget, so only this protocol tells the encoders apart on hunting. Measured on 2 shared
# cores (3 jobs): dpomh-like methods about 6 min per seed, minimap (its CNN) about 50 min.
PRESETS["warm"] = dataclasses.replace(
    PRESETS["quick"],
    description="12v6, warm start (BC + 1 DAgger round) + 245760 PPO timesteps with bc_coef 1, 3 seeds, 50 episodes",
    timesteps=40 * 6144,
    seeds=(0, 1, 2),
    episodes=50,
    hyperparams={
        "curriculum": None,
        "learning_rate": 1e-4,
        "clip_range": 0.1,
        "ent_coef": 0.0,
        "bc_coef": 1.0,
        "pretrain": {"steps": 1000, "dagger_rounds": 1, "dagger_steps": 1000, "epochs": 8},
    },
)
# The shipped recipe (zoo_configs/dpomh_tuned.yml: the evader memory, a warm start with DAgger rounds, then
# PPO with the BC term) at about a fifth of its budget: 192,000 teacher/DAgger transitions (the shipped
# policy: 480,000) fitted for 10 epochs (20), then 491,520 PPO timesteps (2,002,944); 100 evaluation
# episodes. Measured on 2 shared cores: dpomh, il and hist over 3 seeds in 77 min (2 workers, a third job
# beside them); one minimap run took 6,759 s (docs/results.md, section 16). On 2026-12-17 (250 m teacher,
# 2 workers, at times a third job) 811-1,497 s per run, 96 min for the nine (section 33).
PRESETS["mid"] = dataclasses.replace(
    PRESETS["warm"],
    description="12v6 with the evader memory, the shipped recipe at ~1/5 of its budget "
    "(192k BC/DAgger transitions + 491520 PPO timesteps), 3 seeds, 100 episodes",
    timesteps=80 * 6144,
    episodes=100,
    hyperparams={
        **PRESETS["warm"].hyperparams,
        "pretrain": {"steps": 2000, "dagger_rounds": 2, "dagger_steps": 1000, "epochs": 10},
    },
    env_kwargs={"evader_memory": True},
)
PRESETS = {name: PRESETS[name] for name in ("smoke", "quick", "warm", "mid", "paper")}  # --help order
DEFAULT_PRESET = "quick"
#: Extensions beyond the paper (named explicitly in ``--methods``).
EXTENSIONS: tuple[str, ...] = ("dpomh_relational",)
DEFAULT_METHODS: tuple[str, ...] = tuple(m for m in METHODS if m not in ABLATIONS + EXTENSIONS)


@dataclass(frozen=True)
class Settings:
    """A fully resolved comparison: a preset with its overrides, and how to run it.

    Fields of :class:`Preset` (minus ``description``) plus:

    :param preset: the preset name.
    :param methods: method names (:data:`METHODS`), in table order.
    :param experiments: experiment names (:data:`EXPERIMENTS`), in run order.
    :param out: output folder.
    :param env_kwargs: HuntConfig overrides of training and evaluation worlds (over ``t_max``).
    :param eval_seed_base: first evaluation episode seed.
    :param workers: parallel training processes (1: in this process).
    :param num_threads: torch threads per process.
    :param device: torch device.
    :param progress: progress bars.
    :param command: the command line, recorded in the results.
    :param guard: if set, the separation guard's distance R (m) on every trained method's actions at
        evaluation (:mod:`usvhunt_sb3.policies.guard`); its records and reports get a ``_guard<R>``
        suffix. None: no guard.
    :param guard_horizon: the guard's look-ahead T (s), >= 0; with T > 0 the suffix is ``_guard<R>h<T>``.
    :param guard_sparse: ``(R, T, K)``: a USV that sees fewer than K friends gets the guard of R m with a
        T s look-ahead instead (:func:`usvhunt_sb3.policies.guard.guard_actions`); needs ``guard``.
        None: one guard for every USV.
    """

    preset: str
    methods: tuple[str, ...]
    experiments: tuple[str, ...]
    out: Path
    scenarios: tuple[str, ...]
    scaling_scenarios: tuple[str, ...]
    base_scenario: str
    generalization_scenarios: tuple[str, ...]
    max_failures: int
    failure_interval: float
    timesteps: int | None
    seeds: tuple[int, ...]
    episodes: int
    t_max: float | None
    hyperparams: Mapping[str, Any] = field(default_factory=dict)
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    eval_seed_base: int = EVAL_SEED_BASE
    workers: int = 1
    num_threads: int = 1
    device: str = "auto"
    progress: bool = False
    command: str = ""
    guard: float | None = None
    guard_horizon: float = 0.0
    guard_sparse: SparseGuard | None = None

    @property
    def suffix(self) -> str:
        """``_guard<R>`` (``_guard<R>h<T>``, ``_guard<R>_below<K>_guard<R'>h<T'>``) when guarded, else empty."""
        return "" if self.guard is None else "_" + guard_label(self.guard, self.guard_horizon, self.guard_sparse)

    def world_kwargs(self) -> dict[str, Any]:
        """HuntConfig overrides shared by every training and evaluation world."""
        kw: dict[str, Any] = {} if self.t_max is None else {"t_max": float(self.t_max)}
        kw.update(self.env_kwargs)
        return kw

    def to_dict(self) -> dict[str, Any]:
        """Plain (JSON-serialisable) fields."""
        return to_plain({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})


_PRESET_FIELDS = tuple(f.name for f in dataclasses.fields(Preset) if f.name != "description")


# ---------------------------------------------------------------------------------- validation
def _names(field_name: str, value: str | Sequence[str], valid: Iterable[str], allow_all: bool = False) -> tuple:
    items = [s.strip() for s in value.split(",")] if isinstance(value, str) else [str(s).strip() for s in value]
    items = [s for s in items if s]
    valid = list(valid)
    if allow_all and items == ["all"]:
        return tuple(valid)
    unknown = [s for s in items if s not in valid]
    if unknown or not items:
        extra = " or 'all'" if allow_all else ""
        what = f"unknown {field_name} {unknown}" if unknown else f"no {field_name} given"
        raise ValueError(f"{what}; valid {field_name}: {', '.join(valid)}{extra}")
    return tuple(dict.fromkeys(items))  # drop repeats, keep order


def _scenario(field_name: str, value: str) -> str:
    try:
        n, m = parse_scenario(str(value))
        HuntConfig.from_scenario(f"{n}v{m}")
    except ValueError as err:
        raise ValueError(f"{field_name}: {err}") from None
    return f"{n}v{m}"


def _scenarios(field_name: str, value: str | Sequence[str]) -> tuple[str, ...]:
    items = [s.strip() for s in value.split(",")] if isinstance(value, str) else [str(s) for s in value]
    items = [s for s in items if s]
    if not items:
        raise ValueError(f"{field_name}: give at least one scenario like '12v6'")
    return tuple(dict.fromkeys(_scenario(field_name, s) for s in items))


def _int(field_name: str, value: Any, low: int, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    try:
        number = float(value) if isinstance(value, str) else value
        if isinstance(number, bool) or not float(number).is_integer():
            raise ValueError
        number = int(number)
    except (TypeError, ValueError):
        raise ValueError(f"{field_name}: expected an integer >= {low}, got {value!r}") from None
    if number < low:
        raise ValueError(f"{field_name}: expected an integer >= {low}, got {value!r}")
    return number


def _float(field_name: str, value: Any, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{field_name}: expected a number > 0, got {value!r}") from None
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"{field_name}: expected a number > 0, got {value!r}")
    return number


def _seeds(value: str | Sequence[int]) -> tuple[int, ...]:
    items = [s for s in value.split(",") if s.strip()] if isinstance(value, str) else list(value)
    if not items:
        raise ValueError("seeds: give at least one seed, e.g. '0,1,2'")
    seeds = tuple(dict.fromkeys(_int("seeds", s, 0) for s in items))
    return seeds  # type: ignore[return-value]


def build_settings(
    preset: str = DEFAULT_PRESET,
    methods: str | Sequence[str] | None = None,
    experiments: str | Sequence[str] | None = None,
    out: str | Path | None = None,
    **overrides: Any,
) -> Settings:
    """Resolve and validate a comparison.

    :param preset: a :data:`PRESETS` name.
    :param methods: method names (comma-separated or a sequence); None: all of :data:`METHODS`.
    :param experiments: experiment names or ``"all"``; None: ``training``.
    :param out: output folder; None: ``results/<timestamp>``.
    :param overrides: :class:`Preset` fields (``scenarios="6v3,12v6"``, ``timesteps=500000``,
        ``seeds="0,1,2"``, ...) and the run fields of :class:`Settings` (``workers``, ``env_kwargs``, ...).
        A given ``hyperparams`` mapping is merged over the preset's.
    :return: the settings.
    :raises ValueError: on an unknown name (listing the valid ones) or a bad value (naming the field).
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {', '.join(PRESETS)}")
    base = PRESETS[preset]
    fixed = {"preset", "methods", "experiments", "out"}
    run_fields = {f.name for f in dataclasses.fields(Settings)} - set(_PRESET_FIELDS) - fixed
    unknown = sorted(set(overrides) - set(_PRESET_FIELDS) - run_fields)
    if unknown:
        raise ValueError(f"unknown setting(s) {unknown}; valid: {sorted(set(_PRESET_FIELDS) | run_fields)}")
    values: dict[str, Any] = {name: getattr(base, name) for name in _PRESET_FIELDS}
    given = {k: v for k, v in overrides.items() if v is not None or k in ("timesteps", "t_max")}
    hp_override = given.pop("hyperparams", None)
    env_override = given.pop("env_kwargs", None)
    values.update(given)
    values["hyperparams"] = merge_hyperparams(dict(base.hyperparams), dict(hp_override or {}))
    values["env_kwargs"] = {**dict(base.env_kwargs), **dict(env_override or {})}

    if isinstance(methods, str):  # "ablations" stands for every ablation method
        methods = ",".join(",".join(ABLATIONS) if m.strip() == "ablations" else m for m in methods.split(","))
    methods_t = _names("methods", DEFAULT_METHODS if methods is None else methods, METHODS)
    experiments_t = _names("experiments", "training" if experiments is None else experiments, EXPERIMENTS, True)
    experiments_t = tuple(e for e in EXPERIMENTS if e in experiments_t)  # always in dependency order
    values["scenarios"] = _scenarios("scenarios", values["scenarios"])
    values["scaling_scenarios"] = _scenarios("scaling_scenarios", values["scaling_scenarios"])
    values["generalization_scenarios"] = _scenarios("generalization_scenarios", values["generalization_scenarios"])
    values["base_scenario"] = _scenario("base_scenario", values["base_scenario"])
    values["timesteps"] = _int("timesteps", values["timesteps"], 1, allow_none=True)
    values["seeds"] = _seeds(values["seeds"])
    values["episodes"] = _int("episodes", values["episodes"], 1)
    values["t_max"] = _float("t_max", values["t_max"], allow_none=True)
    values["failure_interval"] = _float("failure_interval", values["failure_interval"])
    values["max_failures"] = _int("max_failures", values["max_failures"], 0)
    values["workers"] = _int("workers", values.get("workers", 1), 1)
    values["num_threads"] = _int("num_threads", values.get("num_threads", 1), 1)
    values["eval_seed_base"] = _int("eval_seed_base", values.get("eval_seed_base", EVAL_SEED_BASE), 0)
    values["guard"] = _float("guard", values.get("guard"), allow_none=True)
    try:
        horizon = float(values.get("guard_horizon") or 0.0)
    except (TypeError, ValueError):
        raise ValueError(f"guard_horizon: expected a number >= 0 (s), got {values.get('guard_horizon')!r}") from None
    values["guard_horizon"] = check_horizon(horizon, "guard_horizon")
    if values["guard_horizon"] and values["guard"] is None:
        raise ValueError("guard_horizon: needs a guard (--guard R)")
    sparse = values.get("guard_sparse")
    if isinstance(sparse, str):
        try:
            sparse = parse_sparse_guard(sparse)
        except argparse.ArgumentTypeError as exc:
            raise ValueError(f"guard_sparse: {exc}") from None
    values["guard_sparse"] = check_sparse(sparse, "guard_sparse")
    if values["guard_sparse"] is not None and values["guard"] is None:
        raise ValueError("guard_sparse: needs a guard (--guard R)")
    if out is None:
        out = Path("results") / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    settings = Settings(preset=preset, methods=methods_t, experiments=experiments_t, out=Path(out), **values)
    _check_worlds(settings)
    return settings


def _check_worlds(settings: Settings) -> None:
    """Fail before any training if a world or hyperparameter set of the plan is invalid."""
    world = settings.world_kwargs()
    # What another setting owns: a max_failures here would also break the 0-failure evaluations.
    owners = {"n_usvs": "the scenarios", "n_evaders": "the scenarios"}
    owners |= {"max_failures": "--max-failures (robustness)", "failure_interval": "--failure-interval"}
    # A drawn cap (0..k per episode) would leave the robustness tables' "k fail." wrong.
    owners["failures_uniform"] = "--max-failures (the robustness worlds fail exactly that many USVs)"
    if settings.t_max is not None:
        owners["t_max"] = "--t-max"
    refuse_owned_overrides(settings.env_kwargs, owners)
    scenarios = {settings.base_scenario, *settings.scenarios, *settings.scaling_scenarios}
    scenarios |= set(settings.generalization_scenarios)
    for scenario in sorted(scenarios):
        try:
            HuntConfig.from_scenario(scenario, **world)
        except (TypeError, ValueError) as err:
            raise ValueError(f"env_kwargs / t_max ({scenario}): {err}") from None
    if "robustness" in settings.experiments:
        n_usvs = parse_scenario(settings.base_scenario)[0]
        if settings.max_failures > n_usvs:
            raise ValueError(
                f"max_failures: {settings.max_failures} exceeds the {n_usvs} USVs of base_scenario "
                f"{settings.base_scenario}"
            )
        try:  # the robustness worlds' own fields (a failure_interval of whole steps)
            HuntConfig.from_scenario(
                settings.base_scenario,
                **world,
                max_failures=settings.max_failures,
                failure_interval=settings.failure_interval,
            )
        except ValueError as err:
            raise ValueError(f"robustness worlds ({settings.base_scenario}): {err}") from None
    try:
        check_device(settings.device)
    except ValueError as err:
        raise ValueError(f"device: {err}") from None
    built: set[tuple[str, str]] = set()
    for job in plan_jobs(settings):
        method = METHODS[job.method]
        if method.trained and job.train_scenario is not None:
            try:
                hp = _target_hyperparams(settings, method.algo, job.train_scenario)
                key = (method.algo, job.train_scenario)
                if key not in built:  # the constructors check what validation does not
                    built.add(key)
                    check_model_builds(method.algo, job.train_scenario, hp)
            except ValueError as err:
                raise ValueError(f"{job.method} on {job.train_scenario}: {err}") from None


# ---------------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class EvalSpec:
    """One evaluation condition of a model.

    :param experiment: the experiment it belongs to.
    :param scenario: evaluation world ``NvM``.
    :param failures: node failures (robustness), 0 otherwise.
    """

    experiment: str
    scenario: str
    failures: int = 0


@dataclass(frozen=True)
class Job:
    """One model (or scripted policy) and the evaluations an experiment needs of it.

    :param method: method name.
    :param train_scenario: training scenario (None for a scripted policy).
    :param seed: training seed.
    :param evals: evaluation conditions.
    """

    method: str
    train_scenario: str | None
    seed: int
    evals: tuple[EvalSpec, ...]


def _experiment_evals(settings: Settings, experiment: str) -> list[tuple[str, EvalSpec]]:
    """``(train scenario, eval condition)`` pairs of one experiment."""
    if experiment == "training":
        return [(s, EvalSpec(experiment, s)) for s in settings.scenarios]
    if experiment == "scaling":
        return [(s, EvalSpec(experiment, s)) for s in settings.scaling_scenarios]
    base = settings.base_scenario
    if experiment == "generalization":
        targets = dict.fromkeys((base, *settings.generalization_scenarios))
        return [(base, EvalSpec(experiment, s)) for s in targets]
    if experiment == "robustness":
        return [(base, EvalSpec(experiment, base, k)) for k in range(settings.max_failures + 1)]
    raise ValueError(f"unknown experiment {experiment!r}; valid experiments: {', '.join(EXPERIMENTS)}")


def plan_jobs(settings: Settings, experiment: str | None = None) -> list[Job]:
    """The jobs of one experiment (or of all selected ones), one per (method, training scenario, seed).

    Scripted methods are not trained: they get one job per evaluation scenario and only the first
    seed (their evaluation depends on the episode seeds only).

    :param settings: the comparison.
    :param experiment: one experiment; None: every experiment of ``settings``.
    :return: the jobs, methods in table order.
    """
    experiments = settings.experiments if experiment is None else (experiment,)
    pairs = [p for e in experiments for p in _experiment_evals(settings, e)]
    jobs: list[Job] = []
    for name in settings.methods:
        method = METHODS[name]
        if method.trained:
            for train_scenario in dict.fromkeys(t for t, _ in pairs):
                evals = tuple(spec for t, spec in pairs if t == train_scenario)
                jobs.extend(Job(name, train_scenario, seed, evals) for seed in settings.seeds)
        else:
            for scenario in dict.fromkeys(spec.scenario for _, spec in pairs):
                evals = tuple(dict.fromkeys(spec for _, spec in pairs if spec.scenario == scenario))
                jobs.append(Job(name, None, settings.seeds[0], evals))
    return jobs


def _target_hyperparams(settings: Settings, algo: str, scenario: str) -> dict[str, Any]:
    """The hyperparameters :func:`train` will use (validates them, gives the target timesteps)."""
    return resolve_hyperparams(
        algo,
        scenario,
        n_timesteps=settings.timesteps,
        env_kwargs=settings.world_kwargs(),
        hyperparams=settings.hyperparams,
    )


def _run_dir(settings: Settings, job: Job) -> Path:
    if job.train_scenario is None:
        return settings.out / "runs" / job.method / f"scripted_{job.seed}"
    return run_dir_for(settings.out / "runs", job.method, job.train_scenario, job.seed)


def _record_path(settings: Settings, job: Job, spec: EvalSpec) -> Path:
    train = "scripted" if job.train_scenario is None else job.train_scenario
    name = f"{train}_seed{job.seed}__{spec.scenario}_f{spec.failures}{settings.suffix}.json"
    return settings.out / "records" / job.method / name


def _eval_key(settings: Settings, job: Job, spec: EvalSpec, hp: Mapping[str, Any] | None) -> dict[str, Any]:
    """Everything an evaluation record depends on; a stored record is reused only if its key matches.

    ``hp`` are the model's resolved training hyperparameters (None for a scripted policy).
    """
    return _json_safe(
        to_plain(
            {
                "method": job.method,
                "train_scenario": job.train_scenario,
                "seed": job.seed,
                "scenario": spec.scenario,
                "failures": spec.failures,
                "failure_interval": settings.failure_interval if spec.failures else None,
                "episodes": settings.episodes,
                "eval_seed_base": settings.eval_seed_base,
                "world": settings.world_kwargs(),
                "hyperparams": None if hp is None else dict(hp),
                # only when guarded, so the records of an unguarded comparison stay valid
                **({} if settings.guard is None or hp is None else {"guard": settings.guard}),
                **({"guard_horizon": settings.guard_horizon} if settings.guard_horizon and hp is not None else {}),
                **({"guard_sparse": list(settings.guard_sparse)} if settings.guard_sparse and hp is not None else {}),
            }
        )
    )


# ---------------------------------------------------------------------------------- one job
@dataclass
class JobOutcome:
    """What a job did (returned from worker processes).

    :param job: the job.
    :param trained: training ran in this invocation.
    :param train_skipped: a finished training was reused.
    :param evaluated: evaluations run.
    :param eval_skipped: finished evaluations reused.
    :param errors: ``(stage, message, traceback file)`` of what failed.
    """

    job: Job
    trained: bool = False
    train_skipped: bool = False
    evaluated: int = 0
    eval_skipped: int = 0
    errors: list[tuple[str, str, str]] = field(default_factory=list)


def _write_json(path: Path, data: Any) -> None:
    """Atomic write: a record file exists only complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_json_safe(data), indent=2, allow_nan=False))
    os.replace(tmp, path)


def _json_safe(value: Any) -> Any:
    """NaN/inf -> None (strict JSON), numpy scalars -> Python."""
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def _read_json(path: Path) -> Any | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _save_error(folder: Path, name: str, stage: str) -> tuple[str, str, str]:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    text = traceback.format_exc()
    path.write_text(text)
    message = text.strip().splitlines()[-1] if text.strip() else "unknown error"
    return stage, message, str(path)


def run_job(job: Job, settings: Settings, progress: bool = False) -> JobOutcome:
    """Train the job's model if needed, then run its missing evaluations; failures are caught.

    Ctrl-C (KeyboardInterrupt) is not caught: the training saves a checkpoint and the interrupt
    ends the comparison. In a worker process, a job handed to it after that is refused at once.

    :param job: the job.
    :param settings: the comparison.
    :param progress: show the training and evaluation progress bars.
    :return: what happened.
    :raises KeyboardInterrupt: on Ctrl-C, or in a worker after an earlier run was interrupted.
    """
    global _INTERRUPTED, _RUNNING
    if _IN_WORKER and _INTERRUPTED:
        raise KeyboardInterrupt("this worker was interrupted before the run started")
    _RUNNING = True
    try:
        return _run_job(job, settings, progress)
    except KeyboardInterrupt:
        _INTERRUPTED = True
        raise
    finally:
        _RUNNING = False


def _run_job(job: Job, settings: Settings, progress: bool) -> JobOutcome:
    import torch

    torch.set_num_threads(settings.num_threads)
    outcome = JobOutcome(job)
    method = METHODS[job.method]
    run_dir = _run_dir(settings, job)
    label = f"{job.method} {job.train_scenario or ''} seed {job.seed}".replace("  ", " ")
    hp: dict[str, Any] | None = None
    train_info: dict[str, Any] = {"timesteps": 0, "train_time_s": 0.0}
    if method.trained:
        assert method.algo is not None and job.train_scenario is not None
        try:
            hp = _target_hyperparams(settings, method.algo, job.train_scenario)
            train_info, outcome.trained = _ensure_trained(settings, job, method.algo, hp, run_dir, progress)
            outcome.train_skipped = not outcome.trained
            (run_dir / "error.txt").unlink(missing_ok=True)
        except Exception:  # one failing run must not stop the comparison
            outcome.errors.append(_save_error(run_dir, "error.txt", "train"))
            log.error("%s: training failed (%s); traceback in %s", label, outcome.errors[-1][1], outcome.errors[-1][2])
            return outcome
    models: dict[str, Any] = {}
    for spec in job.evals:
        path = _record_path(settings, job, spec)
        key = _eval_key(settings, job, spec, hp)
        old = _read_json(path)
        if old is not None and _same_eval_key(old.get("key"), key):
            outcome.eval_skipped += 1
            continue
        error_name = f"error_eval_{spec.scenario}_f{spec.failures}.txt"
        try:
            if method.trained:
                if spec.scenario not in models:
                    world = _world(settings, spec.scenario)
                    model = load_model(run_dir / "model.zip", world, device=settings.device)
                    if settings.guard is not None:  # once per loaded model
                        model = add_separation_guard(
                            model, world, settings.guard, settings.guard_horizon, settings.guard_sparse
                        )
                    models[spec.scenario] = model
                policy: Any = models[spec.scenario]
            else:
                policy = method.policy
            result = evaluate(
                policy,
                _world(settings, spec),
                seeds=eval_seeds(settings.episodes, settings.eval_seed_base),
                deterministic=True,
                difficulty=1.0,
                progress=progress,
            )
            record = _record(settings, job, spec, result, train_info)
            _write_json(path, {"key": key, "record": record, "episodes": result["records"]})
            (run_dir / error_name).unlink(missing_ok=True)
            outcome.evaluated += 1
            log.info(
                "%s -> %s f%d: success %.2f, completion %.1f s, reward/step %.4f",
                label,
                spec.scenario,
                spec.failures,
                record["success_rate"],
                record["completion_time_s"],
                record["reward_per_step"],
            )
        except Exception:
            outcome.errors.append(_save_error(run_dir, error_name, f"eval {spec.scenario} f{spec.failures}"))
            log.error("%s: evaluation on %s failed (%s)", label, spec.scenario, outcome.errors[-1][1])
    return outcome


def _world(settings: Settings, spec: EvalSpec | str) -> HuntConfig:
    """The evaluation world of a condition (or a bare scenario)."""
    if isinstance(spec, str):
        return HuntConfig.from_scenario(spec, **settings.world_kwargs())
    extra: dict[str, Any] = {}
    if spec.failures:
        extra = {"max_failures": spec.failures, "failure_interval": settings.failure_interval}
    return HuntConfig.from_scenario(spec.scenario, **{**settings.world_kwargs(), **extra})


def _same_hyperparams(stored: Any, current: Mapping[str, Any], env_id: str) -> bool:
    """Whether stored (JSON) hyperparameters are ``current``'s (plain JSON form), once the stored ones
    are normalised: a key that a later version added, at its default, is no change (the runs and
    evaluations of an older results folder are reused, not redone)."""
    if stored == current:
        return True
    if not isinstance(stored, Mapping):
        return False
    try:
        normalised = _json_safe(to_plain(dict(validate_hyperparams(dict(stored), env_id))))
    except (TypeError, ValueError):
        return False
    return normalised == current


def _same_eval_key(stored: Any, current: Mapping[str, Any]) -> bool:
    """Whether a stored evaluation key is ``current`` (hyperparameters compared normalised)."""
    if not isinstance(stored, Mapping) or set(stored) != set(current):
        return False
    if any(stored[k] != current[k] for k in current if k != "hyperparams"):
        return False
    if current["hyperparams"] is None or stored["hyperparams"] is None:
        return stored["hyperparams"] == current["hyperparams"]
    return _same_hyperparams(stored["hyperparams"], current["hyperparams"], current["train_scenario"])


def _check_recorded_teacher(run_dir: Path, hp: Mapping[str, Any]) -> None:
    """Refuse to reuse or resume a run whose recorded teacher is not the one ``hp`` gives today.

    The hyperparameters name only the teacher parameters a preset sets; the others are
    ``HeuristicPolicy``'s defaults of the day (``join_weight`` 150 -> 0 on 2026-12-18). A run made
    before such a change, reused beside fresh seeds, would mix two teachers in one comparison.

    :param run_dir: the run's folder (its ``config.yml`` records ``teacher_params``).
    :param hp: the run's resolved hyperparameters.
    :raises ValueError: naming each differing parameter, with the override that reruns the run as it was.
    """
    path = run_dir / "config.yml"
    if not path.is_file():
        return
    import yaml

    kept, now = recorded_teacher(yaml.safe_load(path.read_text()) or {}, hp)
    differ = sorted(k for k in set(kept) | set(now) if kept.get(k) != now.get(k))
    if differ:
        was = " ".join(f"teacher_kwargs.{k}={kept[k]:g}" for k in differ if k in kept)
        raise ValueError(
            f"compare: the run in {run_dir} was trained with another teacher ("
            + ", ".join(f"{k}: recorded {kept.get(k, 'absent')}, now {now.get(k, 'absent')}" for k in differ)
            + f"; HeuristicPolicy's defaults changed since); use another --out, with --hyperparams {was} "
            "to train as it was"
        )


def _ensure_trained(
    settings: Settings, job: Job, algo: str, hp: Mapping[str, Any], run_dir: Path, progress: bool
) -> tuple[dict[str, Any], bool]:
    """Train (or resume training) unless a finished run with the same hyperparameters exists."""
    _check_recorded_teacher(run_dir, hp)
    marker = run_dir / "compare_train.json"
    info = _read_json(marker)
    hp_plain = _json_safe(to_plain(dict(hp)))
    if (
        info is not None
        and _same_hyperparams(info.get("hyperparams"), hp_plain, job.train_scenario)
        and (run_dir / "model.zip").is_file()
    ):
        return info, False
    # A shorter finished run that this one continues (only n_timesteps differs): its time counts too.
    earlier = 0.0
    if (
        info is not None
        and isinstance(info.get("hyperparams"), Mapping)
        and _same_hyperparams(
            {**info["hyperparams"], "n_timesteps": hp_plain.get("n_timesteps")}, hp_plain, job.train_scenario
        )
        and int(info.get("timesteps") or 0) <= int(hp["n_timesteps"])
    ):
        earlier = float(info.get("train_time_s") or 0.0)
    # The time of interrupted sessions (and of the run they continue) survives the interrupt here:
    # the marker is removed while the run is unfinished.
    spent_path = run_dir / "compare_train_spent.json"
    spent = _read_json(spent_path)
    if isinstance(spent, Mapping) and info is None:
        earlier = float(spent.get("train_time_s") or 0.0)
    _write_json(spent_path, {"train_time_s": earlier})
    marker.unlink(missing_ok=True)
    start = time.perf_counter()
    # resume=True continues an interrupted (or shorter) run from its last checkpoint, and starts a
    # fresh one when the folder holds none; other hyperparameters than the run's are refused.
    try:
        model, _ = train(
            algo=algo,
            env_id=job.train_scenario,
            n_timesteps=settings.timesteps,
            seed=job.seed,
            log_folder=settings.out / "runs",
            resume=True,
            keep_checkpoints=1,  # the last one is all a resume needs (hist/minimap ones are ~15 MB)
            progress=progress,
            env_kwargs=settings.world_kwargs(),
            hyperparams=settings.hyperparams,
            device=settings.device,
            num_threads=settings.num_threads,
            command=settings.command,
        )
    except BaseException as err:
        _write_json(spent_path, {"train_time_s": earlier + time.perf_counter() - start})
        if isinstance(err, ValueError) and "--resume" in str(err):
            raise ValueError(f"{err} (compare: use another --out for other hyperparameters)") from err
        raise
    elapsed = time.perf_counter() - start + earlier
    info = {
        "target": int(hp["n_timesteps"]),
        "hyperparams": hp_plain,
        "timesteps": int(model.num_timesteps),
        "train_time_s": elapsed,
        "earlier_train_time_s": earlier,
        "timesteps_per_s": int(model.num_timesteps) / elapsed if elapsed > 0 else None,
    }
    _write_json(marker, info)
    spent_path.unlink(missing_ok=True)
    log.info(
        "%s %s seed %d: trained %d timesteps in %.0f s",
        job.method,
        job.train_scenario,
        job.seed,
        info["timesteps"],
        elapsed,
    )
    return info, True


def _record(
    settings: Settings, job: Job, spec: EvalSpec, result: Mapping[str, Any], train_info: Mapping[str, Any]
) -> dict[str, Any]:
    """The flat results record of one evaluation (ARCHITECTURE.md, "Results files")."""
    n_usvs, n_evaders = parse_scenario(spec.scenario)
    record: dict[str, Any] = {
        "experiment": spec.experiment,
        "method": job.method,
        "scenario": spec.scenario,
        "n_usvs": n_usvs,
        "n_evaders": n_evaders,
        "train_scenario": job.train_scenario,
        "seed": job.seed,
        "timesteps": int(train_info.get("timesteps", 0)),
        "episodes": int(result["episodes"]),
        "failures": spec.failures,
        "failure_interval": settings.failure_interval if spec.failures else None,
        "t_max": float(result["t_max"]),
    }
    for metric in METRICS:
        stats = result["metrics"][metric]
        record[metric] = stats["mean"]
        record[f"{metric}_std"] = stats["std"]
        record[f"{metric}_ci95_low"] = stats["ci95_low"]
        record[f"{metric}_ci95_high"] = stats["ci95_high"]
    record.update(
        {
            "efficiency": None,
            "train_time_s": train_info.get("train_time_s"),
            "eval_time_s": float(result["wall_time_s"]),
            "eval_seed_base": settings.eval_seed_base,
            "guard": settings.guard if METHODS[job.method].trained else None,
            "guard_horizon": settings.guard_horizon if METHODS[job.method].trained and settings.guard else None,
            "guard_sparse": (
                list(settings.guard_sparse) if METHODS[job.method].trained and settings.guard_sparse else None
            ),
            "deterministic": True,
            "difficulty": 1.0,
            "command": settings.command,
            "package_version": __version__,
        }
    )
    return record


# ---------------------------------------------------------------------------------- running
@dataclass
class ComparisonResult:
    """What :func:`run_comparison` did and produced.

    :param settings: the comparison.
    :param records: per-seed evaluation records (with ``efficiency`` filled in for robustness).
    :param summary: records aggregated over seeds.
    :param failed: the failed stages: ``method``, ``train_scenario``, ``seed``, ``stage``, ``error``,
        ``traceback``.
    :param stats: counts ``trained``, ``train_skipped``, ``evaluated``, ``eval_skipped``, ``failed``.
    :param files: written output files by kind.
    """

    settings: Settings
    records: list[dict[str, Any]]
    summary: list[dict[str, Any]]
    failed: list[dict[str, Any]]
    stats: dict[str, int]
    files: dict[str, Path]
    markdown: str = ""


def _execute(jobs: list[Job], settings: Settings, desc: str) -> list[JobOutcome]:
    """Run jobs in this process or in ``settings.workers`` spawned processes, with a progress bar."""
    from tqdm.auto import tqdm

    outcomes: list[JobOutcome] = []
    bar = tqdm(total=len(jobs), desc=desc, unit="run", disable=not settings.progress, leave=True)
    try:
        if settings.workers <= 1 or len(jobs) <= 1:
            for job in jobs:
                bar.set_postfix_str(f"{job.method} {job.train_scenario or ''} s{job.seed}")
                outcomes.append(run_job(job, settings, progress=settings.progress))
                bar.update()
        else:
            # spawn: a clean interpreter per worker (no inherited torch thread pools or tqdm locks).
            pool = ProcessPoolExecutor(
                max_workers=min(settings.workers, len(jobs)),
                mp_context=get_context("spawn"),
                initializer=_init_worker,
                initargs=(settings.num_threads,),
            )
            futures: dict[Any, Job] = {}
            try:
                futures = {pool.submit(run_job, job, settings, False): job for job in jobs}
                for future in as_completed(futures):
                    job = futures[future]
                    try:
                        outcomes.append(future.result())
                    except Exception as err:  # e.g. a worker killed by the OS
                        outcome = JobOutcome(job)
                        outcome.errors.append(("worker", f"{type(err).__name__}: {err}", ""))
                        log.error("%s %s seed %d: worker failed: %s", job.method, job.train_scenario, job.seed, err)
                        outcomes.append(outcome)
                    bar.update()
            except KeyboardInterrupt:
                _stop_workers(pool, futures)
                raise
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        bar.close()
    return outcomes


def _stop_workers(pool: ProcessPoolExecutor, futures: Mapping[Any, Job]) -> None:
    """After Ctrl-C in the main process: start no queued run, and interrupt the running ones.

    The workers ignore SIGINT (a terminal's Ctrl-C reaches the whole process group, and an interrupt
    inside the pool's queues can hang its shutdown); the main process sends them SIGUSR1 instead,
    which interrupts a run in progress (it saves a checkpoint) and makes the worker refuse the job
    queued to it (:func:`run_job`). Without this the pool's shutdown would wait for every queued
    run to be trained.
    """
    import signal

    for future in futures:
        future.cancel()  # those not yet handed to a worker
    if not hasattr(signal, "SIGUSR1"):
        return
    for process in list(getattr(pool, "_processes", {}).values()):
        if process.is_alive():
            os.kill(process.pid, signal.SIGUSR1)


#: True in a worker process of :func:`_execute` (set by its initializer).
_IN_WORKER = False
#: True in a worker process once it got Ctrl-C: it starts no further run.
_INTERRUPTED = False
#: True in a worker process while :func:`run_job` runs.
_RUNNING = False


def _worker_interrupt(signum: int, frame: Any) -> None:
    """A worker's interrupt (SIGUSR1 from the main process): interrupt the run in progress (it
    checkpoints), never the pool's own plumbing."""
    global _INTERRUPTED
    _INTERRUPTED = True
    if _RUNNING:
        raise KeyboardInterrupt(f"signal {signum}")


def _init_worker(num_threads: int) -> None:
    global _IN_WORKER
    import signal

    _IN_WORKER = True
    if hasattr(signal, "SIGUSR1"):  # POSIX; elsewhere a worker keeps the default Ctrl-C
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the main process passes Ctrl-C on as SIGUSR1
        signal.signal(signal.SIGUSR1, _worker_interrupt)
    import torch

    torch.set_num_threads(num_threads)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(processName)s %(message)s")


def run_comparison(settings: Settings) -> ComparisonResult:
    """Run the selected experiments in order, then write the results, tables and plots.

    :param settings: from :func:`build_settings`.
    :return: the records, summary, failures and counts (see :class:`ComparisonResult`).
    """
    import torch

    torch.set_num_threads(settings.num_threads)
    settings.out.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(settings.out / "compare.log")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    started = time.time()
    try:
        log.info("compare: %s", settings.command or "(python API)")
        log.info(
            "preset %s, methods %s, experiments %s, out %s",
            settings.preset,
            ",".join(settings.methods),
            ",".join(settings.experiments),
            settings.out,
        )
        stats = dict.fromkeys(("trained", "train_skipped", "evaluated", "eval_skipped", "failed"), 0)
        failed: list[dict[str, Any]] = []
        broken: set[tuple[str, str | None, int]] = set()  # trainings that failed in this invocation
        for experiment in settings.experiments:
            jobs = [j for j in plan_jobs(settings, experiment) if (j.method, j.train_scenario, j.seed) not in broken]
            log.info("experiment %s: %d runs", experiment, len(jobs))
            for outcome in _execute(jobs, settings, desc=experiment):
                job = outcome.job
                log.info(
                    "run %s %s seed %d: %s, %d evaluated, %d reused, %d failed",
                    job.method,
                    job.train_scenario or "(scripted)",
                    job.seed,
                    "trained" if outcome.trained else "training reused" if outcome.train_skipped else "no training",
                    outcome.evaluated,
                    outcome.eval_skipped,
                    len(outcome.errors),
                )
                stats["trained"] += outcome.trained
                stats["train_skipped"] += outcome.train_skipped
                stats["evaluated"] += outcome.evaluated
                stats["eval_skipped"] += outcome.eval_skipped
                for stage, message, path in outcome.errors:
                    if stage in ("train", "worker"):
                        broken.add((job.method, job.train_scenario, job.seed))
                    failed.append(
                        {
                            "experiment": experiment,
                            "method": job.method,
                            "train_scenario": job.train_scenario,
                            "seed": job.seed,
                            "stage": stage,
                            "error": message,
                            "traceback": path,
                        }
                    )
            # Partial results after every experiment: a long run can be inspected while it goes on.
            result = _report(settings, stats | {"failed": len(failed)}, failed, started, final=False)
        result = _report(settings, stats | {"failed": len(failed)}, failed, started, final=True)
        log.info(
            "done in %.0f s: %d trained, %d reused, %d evaluations, %d reused, %d failed",
            time.time() - started,
            stats["trained"],
            stats["train_skipped"],
            stats["evaluated"],
            stats["eval_skipped"],
            len(failed),
        )
        return result
    finally:
        log.removeHandler(handler)
        handler.close()


# ---------------------------------------------------------------------------------- aggregation
def _load_records(settings: Settings) -> tuple[list[dict[str, Any]], dict[tuple, list[dict[str, Any]]]]:
    """Records of every planned evaluation that exists and matches the settings, and their episodes."""
    records: list[dict[str, Any]] = []
    episodes: dict[tuple, list[dict[str, Any]]] = {}
    resolved: dict[tuple[str, str], dict[str, Any]] = {}
    for experiment in settings.experiments:
        for job in plan_jobs(settings, experiment):
            hp = None
            if job.train_scenario is not None:
                tid = (job.method, job.train_scenario)
                if tid not in resolved:
                    algo = METHODS[job.method].algo
                    resolved[tid] = _target_hyperparams(settings, algo, job.train_scenario)  # type: ignore[arg-type]
                hp = resolved[tid]
            for spec in job.evals:
                data = _read_json(_record_path(settings, job, spec))
                # A record left by an earlier invocation with other settings is not a result of this one.
                # The same test as the one that skipped it (_run_job): a record reused there is reported.
                if data is None or not _same_eval_key(data.get("key"), _eval_key(settings, job, spec, hp)):
                    continue
                record = dict(data["record"], experiment=experiment)
                records.append(record)
                episodes[_record_id(record)] = data.get("episodes", [])
    return records, episodes


def _record_id(record: Mapping[str, Any]) -> tuple:
    return (
        record["experiment"],
        record["method"],
        record["train_scenario"],
        record["scenario"],
        record["failures"],
        record["seed"],
    )


def _group_id(record: Mapping[str, Any]) -> tuple:
    return _record_id(record)[:-1]


def _aggregate(
    settings: Settings, records: list[dict[str, Any]], episodes: Mapping[tuple, list[dict[str, Any]]]
) -> list[dict[str, Any]]:
    """One summary row per (experiment, method, training scenario, scenario, failures)."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault(_group_id(record), []).append(record)
    summary = []
    for members in groups.values():
        pooled = [e for r in members for e in episodes.get(_record_id(r), [])]
        first = members[0]
        row: dict[str, Any] = {
            k: first[k]
            for k in ("experiment", "method", "scenario", "n_usvs", "n_evaders", "train_scenario", "failures")
        }
        row.update(
            {
                "seeds": sorted(r["seed"] for r in members),
                "n_seeds": len(members),
                "timesteps": int(round(float(np.mean([r["timesteps"] for r in members])))),
                "episodes": len(pooled),
                "failure_interval": first["failure_interval"],
                "t_max": first["t_max"],
            }
        )
        stats = summarise(pooled) if pooled else {}
        for metric in METRICS:
            s = stats.get(metric) or confidence_interval([r[metric] for r in members])
            row[metric] = s["mean"]
            row[f"{metric}_std"] = s["std"]
            row[f"{metric}_ci95_low"] = s["ci95_low"]
            row[f"{metric}_ci95_high"] = s["ci95_high"]
            row[f"{metric}_ci95_half_width"] = s["ci95_half_width"]
            seed_means = [r[metric] for r in members]
            row[f"{metric}_seed_std"] = float(np.std(seed_means, ddof=1)) if len(seed_means) > 1 else None
        times = [r["train_time_s"] for r in members if r.get("train_time_s")]
        row["train_time_s"] = float(np.mean(times)) if times else None
        row["efficiency"] = None
        row["command"] = settings.command
        row["package_version"] = __version__
        summary.append(row)
    _fill_efficiency(summary)
    order = {m: i for i, m in enumerate(settings.methods)}
    experiment_order = {e: i for i, e in enumerate(EXPERIMENTS)}
    summary.sort(
        key=lambda r: (
            experiment_order[r["experiment"]],
            order.get(r["method"], 99),
            r["n_usvs"],
            r["failures"],
        )
    )
    return summary


def _fill_efficiency(rows: list[dict[str, Any]]) -> None:
    """Robustness efficiency: reward per step over the same method's (and seed's) no-failure value.

    A summary row is divided only by the no-failure row of the same training seeds: after a failed
    run (or in a partial table) the two may hold different seeds, and that cell stays empty.

    :param rows: per-seed records (with ``seed``) or summary rows (with ``seeds``), modified in place.
    """

    def key(row: Mapping[str, Any]) -> tuple:
        seeds = tuple(row["seeds"]) if "seeds" in row else row.get("seed")
        return row["method"], row["train_scenario"], row["scenario"], seeds

    baseline = {key(r): r["reward_per_step"] for r in rows if r["experiment"] == "robustness" and r["failures"] == 0}
    for row in rows:
        if row["experiment"] == "robustness":
            base = baseline.get(key(row))
            # A ratio to a non-positive baseline has no meaning as an efficiency.
            row["efficiency"] = row["reward_per_step"] / base if base is not None and base > 0 else None


#: Metrics of the seed-paired gap table (the issue's "gap as mean +- CI over seeds").
GAP_METRICS: tuple[str, ...] = ("success_rate", "completion_time_s", "reward_per_step", "captures_per_episode")


def seed_gaps(settings: Settings, records: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Gap of the reference method over every other method, paired by training seed.

    The reference is the first trained method of ``settings.methods`` (``dpomh`` in the default
    order). For each condition (experiment, training scenario, scenario, failures) and metric,
    ``gap = reference - other`` per training seed both have (a scripted method, evaluated once, is
    paired with every seed of the reference); the row gives the mean gap and its 95 % Student-t
    interval over seeds, which is what "better by more than the seed noise" is about (the episode
    CIs of the summary ignore the variation between training seeds).

    :param settings: the comparison.
    :param records: per-seed evaluation records.
    :return: one row per (condition, other method), ``<metric>_gap`` and ``<metric>_gap_ci95_half_width``
        (None for a single seed).
    """
    trained = [m for m in settings.methods if METHODS[m].trained]
    if not trained:
        return []
    reference = trained[0]
    groups: dict[tuple, dict[str, dict[int, Mapping[str, Any]]]] = {}
    scripted: dict[tuple, dict[str, dict[int, Mapping[str, Any]]]] = {}  # no training scenario
    for r in records:
        condition = (r["experiment"], r["scenario"], r["failures"])
        if r["train_scenario"] is None:
            scripted.setdefault(condition, {}).setdefault(r["method"], {})[r["seed"]] = r
        else:
            groups.setdefault((*condition, r["train_scenario"]), {}).setdefault(r["method"], {})[r["seed"]] = r
    order = {m: i for i, m in enumerate(settings.methods)}
    rows = []
    for (experiment, scenario, failures, train_scenario), trained_by_method in groups.items():
        ref = trained_by_method.get(reference)
        if ref is None:
            continue
        by_method = {**trained_by_method, **scripted.get((experiment, scenario, failures), {})}
        for method in sorted(by_method, key=lambda m: order.get(m, 99)):
            if method == reference:
                continue
            other = by_method[method]
            if METHODS[method].trained:
                pairs = [(ref[s], other[s]) for s in sorted(set(ref) & set(other))]
            else:
                only = next(iter(other.values()))
                pairs = [(ref[s], only) for s in sorted(ref)]
            if not pairs:
                continue
            row: dict[str, Any] = {
                "experiment": experiment,
                "train_scenario": train_scenario,
                "scenario": scenario,
                "failures": failures,
                "reference": reference,
                "method": method,
                "n_seeds": len(pairs),
            }
            for metric in GAP_METRICS:
                ci = confidence_interval([a[metric] - b[metric] for a, b in pairs])
                row[f"{metric}_gap"] = ci["mean"]
                half = ci["ci95_half_width"]
                row[f"{metric}_gap_ci95_half_width"] = half if math.isfinite(half) else None
            rows.append(row)
    return rows


# ---------------------------------------------------------------------------------- reporting
def _versions() -> dict[str, Any]:
    meta = run_metadata()
    extra = {"machine": meta["machine"], "git_commit": meta["git_commit"]}
    return {"usvhunt_sb3": __version__, **meta["versions"], **extra}


_CSV_SKIP = ("seeds",)


def _write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    columns: list[str] = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row.get(k)) for k in columns})
    os.replace(tmp, path)


def _csv_value(value: Any) -> Any:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, list | tuple):
        return " ".join(str(v) for v in value)
    return value


def _report(
    settings: Settings, stats: dict[str, int], failed: list[dict[str, Any]], started: float, final: bool
) -> ComparisonResult:
    """Write results.json, the CSVs, results.md and the plots from the record files."""
    from . import plots

    records, episodes = _load_records(settings)
    _fill_efficiency(records)
    summary = _aggregate(settings, records, episodes)
    curves = _training_curves(settings)
    out = settings.out
    files: dict[str, Path] = {}
    # Results of experiments not run by this invocation stay (e.g. `training` then `robustness` later).
    sfx = settings.suffix
    old = _read_json(out / f"results{sfx}.json") or {}
    kept = [e for e in old.get("experiments", []) if e not in settings.experiments]
    records = [r for r in old.get("records", []) if r.get("experiment") in kept] + records
    summary = [r for r in old.get("summary", []) if r.get("experiment") in kept] + summary
    experiments = [e for e in EXPERIMENTS if e in kept or e in settings.experiments]
    document = {
        "command": settings.command,
        "package_version": __version__,
        "versions": _versions(),
        "settings": settings.to_dict(),
        "experiments": experiments,
        "started": _dt.datetime.fromtimestamp(started).isoformat(timespec="seconds"),
        "finished": _dt.datetime.now().isoformat(timespec="seconds") if final else None,
        "wall_time_s": time.time() - started,
        "complete": final,
        "ci_method": "Student t, 95%, over all episodes of all seeds (sample std, ddof=1); success_rate: Wilson score",
        "stats": stats,
        "failed": failed,
        "records": records,
        "summary": summary,
        "gaps": seed_gaps(settings, records),
    }
    files["json"] = out / f"results{sfx}.json"
    _write_json(files["json"], document)
    files["records_csv"] = out / f"records{sfx}.csv"
    _write_csv(files["records_csv"], records)
    files["summary_csv"] = out / f"summary{sfx}.csv"
    _write_csv(files["summary_csv"], summary)
    if curves:
        files["curves_csv"] = out / "curves.csv"
        _write_csv(files["curves_csv"], curves)
    markdown = render_markdown(settings, summary, failed, document)
    files["markdown"] = out / f"results{sfx}.md"
    files["markdown"].write_text(markdown)
    try:
        files.update(plots.plot_all(summary, curves, out / f"plots{sfx}", methods=settings.methods))
    except Exception:  # a plotting bug must not lose the numbers
        log.exception("plotting failed; the JSON/CSV/Markdown results are complete")
    return ComparisonResult(settings, records, summary, failed, stats, files, markdown)


def _training_curves(settings: Settings) -> list[dict[str, Any]]:
    """Training scalars (``hunt/fleet_reward``, ``hunt/success_rate``) of the training-experiment runs."""
    if "training" not in settings.experiments:
        return []
    from .plots import read_tensorboard

    rows: list[dict[str, Any]] = []
    for job in plan_jobs(settings, "training"):
        if job.train_scenario is None:
            continue
        tb = _run_dir(settings, job) / "tb"
        for tag, points in read_tensorboard(tb, ("hunt/fleet_reward", "hunt/success_rate")).items():
            for step, value in points:
                rows.append(
                    {
                        "method": job.method,
                        "scenario": job.train_scenario,
                        "seed": job.seed,
                        "tag": tag,
                        "step": step,
                        "value": value,
                    }
                )
    return rows


def _fmt(row: Mapping[str, Any], metric: str, digits: int) -> str:
    mean = row.get(metric)
    if mean is None or (isinstance(mean, float) and not math.isfinite(mean)):
        return "–"
    half = row.get(f"{metric}_ci95_half_width")
    if half is None or not math.isfinite(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


_COLUMNS = (
    ("success rate", "success_rate", 2),
    ("completion time (s)", "completion_time_s", 1),
    ("reward / step", "reward_per_step", 4),
    ("collisions / ep.", "collisions_per_episode", 2),
    ("captures / ep.", "captures_per_episode", 2),
)


def _gap_table(gaps: Sequence[Mapping[str, Any]]) -> str:
    """Markdown of :func:`seed_gaps` rows of one experiment."""
    digits = {"success_rate": 2, "completion_time_s": 1, "reward_per_step": 4, "captures_per_episode": 2}
    titles = {c[1]: c[0] for c in _COLUMNS}

    def cell(g: Mapping[str, Any], metric: str) -> str:
        d, half = digits[metric], g[f"{metric}_gap_ci95_half_width"]
        text = f"{g[f'{metric}_gap']:+.{d}f}"
        return text if half is None else f"{text} ± {half:.{d}f}"

    header = ["method", "scenario", "seeds", *(titles[m] for m in GAP_METRICS)]
    body = [[g["method"], g["scenario"], str(g["n_seeds"]), *(cell(g, m) for m in GAP_METRICS)] for g in gaps]
    intro = (
        f"**{gaps[0]['reference']} minus each method, paired by training seed** (mean ± 95 % CI over seeds; "
        "a scripted method is paired with every seed; a negative completion time means faster):"
    )
    return intro + "\n\n" + _table(header, body)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _pivot(
    rows: Sequence[Mapping[str, Any]], methods: Sequence[str], column: str, metric: str, digits: int
) -> tuple[list[str], list[list[str]]]:
    keys = sorted(
        dict.fromkeys(r[column] for r in rows), key=lambda v: parse_scenario(v)[0] if isinstance(v, str) else v
    )
    cells = {(r["method"], r[column]): r for r in rows}
    body = []
    for m in methods:
        if any(k2 == m for k2, _ in cells):
            body.append([m] + [_fmt(cells[(m, k)], metric, digits) if (m, k) in cells else "–" for k in keys])
    return [str(k) for k in keys], body


def render_markdown(
    settings: Settings,
    summary: Sequence[Mapping[str, Any]],
    failed: Sequence[Mapping[str, Any]],
    document: Mapping[str, Any],
) -> str:
    """The Markdown report: one section per experiment, failures, and how the numbers were made.

    :param settings: the comparison.
    :param summary: aggregated rows.
    :param failed: failed stages.
    :param document: the results document (command, versions).
    :return: Markdown text.
    """
    versions = document.get("versions", {})
    seeds = ",".join(str(s) for s in settings.seeds)
    parts = [
        f"# Method comparison ({settings.preset} preset)",
        "",
        f"Command: `{settings.command or '(python API)'}`  ",
        f"usvhunt_sb3 {__version__} (git {versions.get('git_commit') or 'unknown'}), torch "
        f"{versions.get('torch')}, stable-baselines3 {versions.get('stable-baselines3')}, "
        f"sb3-contrib {versions.get('sb3-contrib')}  ",
        f"Evaluation: {settings.episodes} episodes per model (seeds {settings.eval_seed_base}.."
        f"{settings.eval_seed_base + settings.episodes - 1}, the same for every method), deterministic "
        f"actions, full difficulty, t_max {settings.world_kwargs().get('t_max', HuntConfig().t_max):g} s; "
        f"training seeds {seeds}. "
        "Values: mean ± 95 % CI half-width (Student t; success: Wilson, the larger side) over all episodes "
        "of all seeds; completion "
        "time is t_max when not completed.",
    ]
    if settings.guard is not None:
        parts += [
            "",
            f"**Separation guard {settings.guard:g} m**: every trained method's actions pass through the "
            f"guard of `usvhunt_sb3.policies.guard` (a push away from friends closer than {settings.guard:g} m"
            + (f" within the next {settings.guard_horizon:g} s" if settings.guard_horizon else "")
            + ", not learned)"
            + (
                f"; a USV that sees fewer than {settings.guard_sparse[2]} friends gets the guard of "
                f"{settings.guard_sparse[0]:g} m within the next {settings.guard_sparse[1]:g} s instead"
                if settings.guard_sparse
                else ""
            )
            + "; the scripted methods run unchanged.",
        ]
    if not document.get("complete", True):
        parts += ["", "**Partial results: the comparison is still running.**"]
    by_exp: dict[str, list[Mapping[str, Any]]] = {}
    for row in summary:
        by_exp.setdefault(row["experiment"], []).append(row)
    methods = list(dict.fromkeys([*settings.methods, *(r["method"] for r in summary)]))
    for experiment in EXPERIMENTS:
        rows = by_exp.get(experiment)
        if not rows:
            continue
        parts += ["", f"## {experiment.capitalize()}", ""]
        if experiment in ("training", "scaling"):
            if experiment == "scaling":
                parts += ["Each method trained and evaluated on each fleet size (Fig. 15).", ""]
            header = ["method", "scenario", "timesteps", "episodes", *(c[0] for c in _COLUMNS), "train (s)"]
            body = [
                [r["method"], r["scenario"], f"{r['timesteps']:,}" if r["timesteps"] else "–", str(r["episodes"])]
                + [_fmt(r, key, d) for _, key, d in _COLUMNS]
                + [f"{r['train_time_s']:.0f}" if r.get("train_time_s") else "–"]
                for r in rows
            ]
            parts.append(_table(header, body))
            gaps = [g for g in document.get("gaps", []) if g["experiment"] == experiment]
            if gaps:
                parts += ["", _gap_table(gaps)]
        elif experiment == "generalization":
            parts += [
                f"Models trained on {settings.base_scenario}, evaluated unchanged on larger fleets (Fig. 16).",
                "",
            ]
            for title, key, digits in (_COLUMNS[2], _COLUMNS[1], _COLUMNS[0]):
                keys, body = _pivot(rows, methods, "scenario", key, digits)
                parts += [f"**{title}**", "", _table(["method", *keys], body), ""]
        elif experiment == "robustness":
            parts += [
                f"{settings.base_scenario}, one USV failing every {settings.failure_interval:g} s up to the given "
                "number of failures. Efficiency = reward per step / the method's no-failure reward per step "
                "(Tables 5 and 6; – where the no-failure reward per step is not positive).",
                "",
            ]
            keys, body = _pivot(rows, methods, "failures", "completion_time_s", 1)
            parts += ["**completion time (s)**", "", _table(["method", *[f"{k} fail." for k in keys]], body), ""]
            eff_rows = [{**r, "efficiency_ci95_half_width": None} for r in rows]
            keys, body = _pivot(eff_rows, methods, "failures", "efficiency", 3)
            parts += ["**efficiency**", "", _table(["method", *[f"{k} fail." for k in keys]], body), ""]
            keys, body = _pivot(rows, methods, "failures", "success_rate", 2)
            parts += ["**success rate**", "", _table(["method", *[f"{k} fail." for k in keys]], body)]
    if failed:
        parts += ["", "## Failed runs", ""]
        body = [
            [f["method"], str(f["train_scenario"] or "–"), str(f["seed"]), f["stage"], f["error"], f["traceback"]]
            for f in failed
        ]
        parts.append(_table(["method", "train scenario", "seed", "stage", "error", "traceback"], body))
    return "\n".join(parts).rstrip() + "\n"


# ---------------------------------------------------------------------------------- CLI
def _parser() -> argparse.ArgumentParser:
    presets = "\n".join(f"  {name:6s} {p.description}" for name, p in PRESETS.items())
    methods = "\n".join(f"  {name:13s} {m.description}" for name, m in METHODS.items())
    p = argparse.ArgumentParser(
        prog="python benchmarks/compare.py",
        description="Train and evaluate the hunting methods the same way; write tables, plots and records.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"presets:\n{presets}\n\nmethods:\n{methods}\n\nexperiments: {', '.join(EXPERIMENTS)}, all",
    )
    p.add_argument("--preset", default=DEFAULT_PRESET, help=f"one of {', '.join(PRESETS)} (default: quick)")
    p.add_argument(
        "--methods",
        default=",".join(DEFAULT_METHODS),
        help=f"comma-separated; 'ablations': the five dpomh_* ablations (default: {','.join(DEFAULT_METHODS)})",
    )
    p.add_argument("--experiment", "--experiments", dest="experiments", default="training", help="or 'all'")
    p.add_argument("--out", default=None, help="output folder (default: results/<timestamp>); reuse it to resume")
    g = p.add_argument_group("preset fields (override the preset)")
    g.add_argument("--scenarios", default=None, help="training experiment scenarios, e.g. 6v3,12v6")
    g.add_argument("--scaling-scenarios", default=None, help="scaling experiment scenarios")
    g.add_argument("--base-scenario", default=None, help="scenario of the generalization/robustness models")
    g.add_argument("--generalization-scenarios", default=None, help="e.g. 24v12,36v18,48v24")
    g.add_argument("--max-failures", default=None, help="robustness: evaluate 0..K failures")
    g.add_argument("--failure-interval", default=None, help="robustness: seconds between failures")
    g.add_argument("--timesteps", default=None, help="training timesteps over all slots ('yaml': per scenario)")
    g.add_argument("--seeds", default=None, help="training seeds, e.g. 0,1,2")
    g.add_argument("--episodes", default=None, help="evaluation episodes per model and condition")
    g.add_argument("--t-max", default=None, help="episode time limit in s ('default': the env's)")
    g.add_argument("--hyperparams", nargs="+", default=[], metavar="KEY=VALUE", help="hyperparameter overrides")
    g.add_argument("--env-kwargs", nargs="+", default=[], metavar="KEY=VALUE", help="HuntConfig overrides")
    r = p.add_argument_group("running")
    r.add_argument("--workers", default="1", help="parallel training processes (default: 1)")
    r.add_argument("--num-threads", default="1", help="torch threads per process (default: 1)")
    r.add_argument("--device", default="auto", help="torch device (default: auto)")
    r.add_argument("--eval-seed-base", default=None, help=f"first evaluation seed (default: {EVAL_SEED_BASE})")
    r.add_argument(
        "--guard",
        default=None,
        metavar="R",
        help="evaluate every trained method with the separation guard of R m (own result files; training reused)",
    )
    r.add_argument(
        "--guard-horizon",
        default=None,
        metavar="T",
        help="the guard's look-ahead: friends count at their closest within T s (default 0)",
    )
    r.add_argument(
        "--guard-sparse",
        default=None,
        metavar="R:T:K",
        type=parse_sparse_guard,
        help="a USV that sees fewer than K friends gets the guard of R m with a T s look-ahead instead "
        "(e.g. 50:10:11 for 12v6; needs --guard)",
    )
    r.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bars")
    r.add_argument("--dry-run", action="store_true", help="print the settings and the planned runs, run nothing")
    return p


def _settings_from_args(args: argparse.Namespace, command: str) -> Settings:
    overrides: dict[str, Any] = {
        "scenarios": args.scenarios,
        "scaling_scenarios": args.scaling_scenarios,
        "base_scenario": args.base_scenario,
        "generalization_scenarios": args.generalization_scenarios,
        "max_failures": args.max_failures,
        "failure_interval": args.failure_interval,
        "seeds": args.seeds,
        "episodes": args.episodes,
        "workers": args.workers,
        "num_threads": args.num_threads,
        "device": args.device,
        "eval_seed_base": args.eval_seed_base,
        "guard": args.guard,
        "guard_horizon": args.guard_horizon,
        "guard_sparse": args.guard_sparse,
        "progress": sys.stderr.isatty() if args.progress is None else args.progress,
        "command": command,
    }
    if args.timesteps is not None:
        overrides["timesteps"] = None if args.timesteps.lower() == "yaml" else args.timesteps
    if args.t_max is not None:
        overrides["t_max"] = None if args.t_max.lower() == "default" else args.t_max
    if args.hyperparams:
        overrides["hyperparams"] = parse_overrides(args.hyperparams)
    if args.env_kwargs:
        overrides["env_kwargs"] = parse_overrides(args.env_kwargs)
    overrides = {k: v for k, v in overrides.items() if v is not None or k in ("timesteps", "t_max")}
    return build_settings(args.preset, args.methods, args.experiments, args.out, **overrides)


def _print_plan(settings: Settings) -> None:
    print(json.dumps(_json_safe(settings.to_dict()), indent=2))
    for experiment in settings.experiments:
        jobs = plan_jobs(settings, experiment)
        print(f"\n{experiment}: {len(jobs)} runs")
        for job in jobs:
            evals = ", ".join(f"{e.scenario}" + (f" f{e.failures}" if e.failures else "") for e in job.evals)
            width = max(9, *(len(m) for m in settings.methods))
            print(f"  {job.method:{width}s} train {job.train_scenario or '-':7s} seed {job.seed}: eval {evals}")


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (``benchmarks/compare.py``).

    :param argv: arguments (default ``sys.argv[1:]``).
    :return: 0 if every run finished, 1 if some failed (see results.md), 130 after Ctrl-C or SIGTERM;
        bad arguments exit with status 2 and a message naming the field and the valid values.
    """
    import signal
    import threading

    # SIGTERM (`kill PID`, a scheduler's preemption) stops like Ctrl-C: the running runs checkpoint.
    # It is also the only way to stop a comparison started with `nohup ... &` from a script, which
    # starts with SIGINT ignored. Restored on return (main also runs inside other programs, e.g. tests).
    if threading.current_thread() is not threading.main_thread():
        return _main(argv)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        return _main(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    argv_list = list(sys.argv[1:] if argv is None else argv)
    command = shlex.join(["python", "benchmarks/compare.py", *argv_list])
    try:
        settings = _settings_from_args(args, command)
    except ValueError as err:
        parser.error(str(err))
    if args.dry_run:
        _print_plan(settings)
        return 0
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(asctime)s %(message)s", "%H:%M:%S"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
    try:
        if settings.progress:
            from tqdm.contrib.logging import logging_redirect_tqdm

            with logging_redirect_tqdm(loggers=[log]):
                result = run_comparison(settings)
        else:
            result = run_comparison(settings)
    except KeyboardInterrupt:
        print(
            f"\ninterrupted; finished runs are saved. Resume with the same command and --out {settings.out}",
            file=sys.stderr,
        )
        return 130
    print()
    print(result.markdown)
    sfx = settings.suffix
    files = f"results{sfx}.json, records{sfx}.csv, summary{sfx}.csv, results{sfx}.md, plots{sfx}/"
    print(f"results in {settings.out}/ ({files})")
    if result.failed:
        print(f"{len(result.failed)} run(s) failed; see the 'Failed runs' table and their tracebacks", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
