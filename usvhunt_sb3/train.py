"""Train DPOMH-PPO (and its variants) on the hunting world, rl-zoo3 style.

Command line::

    python -m usvhunt_sb3.train --algo dpomh --env usv_hunt-12v6 \\
        [--conf zoo_configs/dpomh.yml] [--n-timesteps N] [--seed S] [--log-folder logs] \\
        [--tensorboard-log DIR] [--eval-freq N] [--eval-episodes K] [--eval-seed-base S] [--save-freq N] \\
        [--keep-checkpoints K] [--resume] [--init-from PATH] [--progress | --no-progress] [--num-threads 1] \\
        [--device cpu] [--verbose 1] [--env-kwargs t_max=200 max_failures=2] \\
        [--hyperparams n_steps=64 learning_rate=lin_1e-3 policy_kwargs.lstm_hidden_size=64]

Python: :func:`train` (same arguments) returns ``(model, run_dir)``.

Run directory ``<log-folder>/<algo>/<env_id>_<seed>/``:

====================================  ==========================================================
``config.yml``                        algo, env id, seed, resolved hyperparameters, HuntConfig,
                                      version, command line; with a teacher, every parameter of
                                      it (``teacher_params``)
``checkpoints/rl_model_<n>_steps.*``  ``.zip`` (the model) + ``.json`` (step counter, PPO wall-clock,
                                      curriculum and best-evaluation state); the last few are kept
``best_model.zip``                    best full-difficulty evaluation (with ``--eval-freq``; on
                                      validation seeds 500000000 + k, not the test seeds 10000 + k)
``pretrained.zip``, ``pretrain.json``  the warm-started model and its report (``pretrain`` section:
                                      behaviour cloning of the heuristic, before PPO)
``pretrain_state/``                   the warm start's progress while it runs (recordings, policy
                                      and optimiser after every epoch); deleted once it is done
``model.zip``                         the final model
``tb/``                               TensorBoard events (unless ``--tensorboard-log`` is given)
====================================  ==========================================================

Step counts (``n_timesteps``, ``--save-freq``, ``--eval-freq``) count transitions over all VecEnv
slots, as SB3's ``num_timesteps`` does: one world step of ``n_envs`` worlds of N USVs is
``n_envs * N`` timesteps.

``--resume`` continues from the last checkpoint of the run directory (after a crash, or Ctrl-C,
which saves a checkpoint first): the step counter (``reset_num_timesteps=False``), the TensorBoard
run, the curriculum and the evaluations (their cadence, episodes, seeds and best score; one that an
interrupt cut short is played again) continue. The saved ``config.yml`` is authoritative; options
given again (``--conf``, ``--init-from``, hyperparameters, ``--eval-episodes``, ``--eval-seed-base``)
must agree with it, except ``--n-timesteps``, which may grow
(the learning-rate and ``bc_coef`` schedules then follow the new total from the current step; a
linear curriculum keeps the ramp it started with). ``hunt/episodes`` counts from 0 again in each
session of a resumed run.
An interrupted warm start resumes too, after its last epoch (``pretrain_state/``). Without a
checkpoint or a warm start, ``--resume`` starts a fresh run.

``--init-from`` starts a new run from saved weights (a model, a run directory, or ``pretrained``
for the shipped policy) instead of a fresh network and its warm start: fine-tuning, e.g. with
failures on (``--env-kwargs max_failures=6``). With ``pretrain.on_init=true`` the warm start runs
on those weights too; ``pretrain.steps=0`` makes it DAgger rounds only, the loaded policy playing
and the teacher labelling its states.

Algorithms are entries of :data:`ALGOS` (name -> class and policy_kwargs overrides);
:func:`register_algo` adds more (the encoder baselines do).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch as th
import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ProgressBarCallback

from . import __version__
from .algos import DPOMHPPO
from .algos.dpomh.dpomh import saved_data_json
from .callbacks import CurriculumCallback, HuntMetricsCallback
from .config import HuntConfig
from .evaluation import VALIDATION_SEED_BASE, HuntEvalCallback, resolve_checkpoint
from .extractors import HistogramExtractor, MinimapExtractor, RelationalFEBExtractor
from .extractors.histogram import HUNT_SET_GEOMETRY, SetGridExtractor, hunt_set_geometry
from .vec_env import make_vec_env
from .zoo import (
    CONF_DIR,
    _same_object,
    algo_kwargs,
    canonical_env_id,
    default_conf_path,
    load_hyperparams,
    merge_hyperparams,
    parse_overrides,
    resolve_conf_path,
    resolve_name,
    to_plain,
    uses_teacher,
    validate_hyperparams,
)

__all__ = [
    "ALGOS",
    "AlgoSpec",
    "CheckpointCallback",
    "TrainingInterrupted",
    "check_device",
    "check_model_builds",
    "find_last_checkpoint",
    "list_checkpoints",
    "main",
    "register_algo",
    "resolve_hyperparams",
    "run_dir_for",
    "train",
]


@dataclass(frozen=True)
class AlgoSpec:
    """An entry of the algorithm registry.

    :param cls: the algorithm class (a :class:`~usvhunt_sb3.algos.DPOMHPPO` subclass or compatible).
    :param policy_kwargs: overrides of the YAML ``policy_kwargs`` (classes or dotted names).
    :param conf: name of the default hyperparameter file (``zoo_configs/<conf>.yml``).
    """

    cls: type[BaseAlgorithm]
    policy_kwargs: Mapping[str, Any] = field(default_factory=dict)
    conf: str = "dpomh"


#: Algorithm name -> spec. ``dpomh``: the paper's method (centralised critic); ``il``: independent
#: learners (the same actor, a critic that reads local observations only); ``hist`` and ``minimap``:
#: the same trainer with the actor's FEB swapped for the paper's grid encoders. The histogram
#: (20 x 24 cells of 20 m) feeds a fully connected layer, as in the histogram observation of
#: Huettenrauch et al. that the paper compares against; the minimap (21 x 21 pixels of 40 m) a
#: small CNN.
ALGOS: dict[str, AlgoSpec] = {
    "dpomh": AlgoSpec(DPOMHPPO, {"centralised_critic": True}),
    "il": AlgoSpec(DPOMHPPO, {"centralised_critic": False}),
    "hist": AlgoSpec(
        DPOMHPPO,
        {
            "features_extractor_class": HistogramExtractor,
            "features_extractor_kwargs": {"n_range": 20, "n_azimuth": 24, "range_cell": 20.0, "conv_channels": ()},
        },
    ),
    "minimap": AlgoSpec(
        DPOMHPPO,
        {
            "features_extractor_class": MinimapExtractor,
            "features_extractor_kwargs": {"size": 21, "pixel_size": 40.0},
        },
    ),
    # Ablations of the FEB (the paper's Table 4): each changes one thing of ``dpomh``.
    "dpomh_nocmp": AlgoSpec(DPOMHPPO, {"centralised_critic": True, "features_extractor_kwargs": {"use_max": False}}),
    "dpomh_nocap": AlgoSpec(DPOMHPPO, {"centralised_critic": True, "features_extractor_kwargs": {"use_mean": False}}),
    "dpomh_dropout": AlgoSpec(DPOMHPPO, {"centralised_critic": True, "features_extractor_kwargs": {"dropout": 0.1}}),
    "dpomh_half": AlgoSpec(DPOMHPPO, {"centralised_critic": True, "features_extractor_kwargs": {"embed_dim": 16}}),
    "dpomh_double": AlgoSpec(DPOMHPPO, {"centralised_critic": True, "features_extractor_kwargs": {"embed_dim": 64}}),
    # An extension beyond the paper: the FEB with friend-evader relation columns on the evader rows.
    "dpomh_relational": AlgoSpec(
        DPOMHPPO,
        {
            "centralised_critic": True,
            "features_extractor_class": RelationalFEBExtractor,
            "features_extractor_kwargs": {"embed_dim": 32},
        },
    ),
}


def register_algo(
    name: str,
    cls: type[BaseAlgorithm] = DPOMHPPO,
    policy_kwargs: Mapping[str, Any] | None = None,
    conf: str = "dpomh",
) -> None:
    """Add (or replace) an algorithm, e.g. a baseline with another features extractor.

    Example: ``register_algo("hist", policy_kwargs={"features_extractor_class": HistogramExtractor})``.
    A ``features_extractor_class`` that differs from the YAML's drops the YAML's
    ``features_extractor_kwargs`` unless the override gives its own.

    :param name: the ``--algo`` name.
    :param cls: algorithm class.
    :param policy_kwargs: overrides of the YAML ``policy_kwargs``.
    :param conf: default hyperparameter file name.
    """
    ALGOS[name] = AlgoSpec(cls, dict(policy_kwargs or {}), conf)


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`train`, after a checkpoint was saved (resume with ``resume=True``).

    :param run_dir: the run directory.
    :param checkpoint: the checkpoint just written (the warm start's state folder, during it).
    :param num_timesteps: the step counter at the interruption.
    :param warm_start: True when the ``pretrain`` warm start was interrupted (before any PPO step).
    """

    def __init__(self, run_dir: Path, checkpoint: Path, num_timesteps: int, warm_start: bool = False) -> None:
        what = "the warm start" if warm_start else f"training at {num_timesteps} timesteps"
        super().__init__(f"{what} interrupted; checkpoint {checkpoint}")
        self.run_dir = run_dir
        self.checkpoint = checkpoint
        self.num_timesteps = num_timesteps
        self.warm_start = warm_start


# ---------------------------------------------------------------------------------- checkpoints
_PREFIX = "rl_model"
#: Folder of a running warm start's progress, in the run directory (see :func:`usvhunt_sb3.imitation.pretrain`).
_PRETRAIN_STATE = "pretrain_state"
_RESUME_SEED_OFFSET = 2**20


class CheckpointCallback(BaseCallback):
    """Save ``rl_model_<n>_steps.zip`` + ``.json`` every ``save_freq`` timesteps, keep the last few.

    Saves between rollouts (after the update, so the step counter matches the data trained on) and
    at the end of training. After Ctrl-C (:meth:`save_interrupted`) in the middle of a rollout, the
    checkpoint has the weights of the last update and its step count: the transitions collected
    since were not trained on, and a resumed run collects them afresh. An interrupt during the
    update itself saves partly updated weights.

    The JSON side file holds the step counter, the PPO wall-clock so far (``ppo_wall_s``, summed
    over resumed sessions, without the warm start) and the state of the curriculum and of the
    evaluation callback, and is written after the zip: a checkpoint counts only when both exist.

    :param save_path: checkpoint folder.
    :param save_freq: timesteps between checkpoints; <= 0 saves only at the end (and on Ctrl-C).
    :param keep: number of checkpoints kept (>= 1).
    :param curriculum: the curriculum callback whose state to save, if any.
    :param evaluation: the evaluation callback whose state to save, if any.
    :param verbose: 1 prints each save.
    """

    def __init__(
        self,
        save_path: str | Path,
        save_freq: int,
        keep: int = 3,
        curriculum: CurriculumCallback | None = None,
        evaluation: HuntEvalCallback | None = None,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if keep < 1:
            raise ValueError(f"keep={keep} must be >= 1 (checkpoints kept)")
        self.save_path = Path(save_path)
        self.save_freq = int(save_freq)
        self.keep = int(keep)
        self.curriculum = curriculum
        self.evaluation = evaluation
        self.last_save_step = 0
        #: PPO wall-clock of earlier sessions of this run (set from the checkpoint resumed from).
        self.wall_offset = 0.0
        self._start = time.perf_counter()
        #: step counter and update counter at the start of the latest rollout
        self._rollout_start: tuple[int, int] | None = None

    def _on_training_start(self) -> None:
        self.last_save_step = max(self.last_save_step, self.num_timesteps)
        self._start = time.perf_counter()

    def _on_rollout_start(self) -> None:
        if self.save_freq > 0 and self.num_timesteps - self.last_save_step >= self.save_freq:
            self.save()
        self._rollout_start = (int(self.num_timesteps), _updates_begun(self.model))

    def _on_training_end(self) -> None:
        self.save_interrupted()  # a callback may have stopped training in the middle of a rollout

    def save_interrupted(self) -> Path:
        """Write the checkpoint of a run that stops: if no update has begun since the latest rollout
        started (interrupted while collecting or labelling it), at that rollout's step count, for the
        weights are those of the update before it.

        :return: the zip path.
        """
        if self._rollout_start is not None:
            steps, updates = self._rollout_start
            if _updates_begun(self.model) == updates:
                self.model.num_timesteps = steps
        return self.save()

    def _on_step(self) -> bool:
        return True

    def save(self) -> Path:
        """Write a checkpoint now.

        :return: the zip path.
        """
        self.save_path.mkdir(parents=True, exist_ok=True)
        steps = int(self.model.num_timesteps)
        stem = self.save_path / f"{_PREFIX}_{steps}_steps"
        tmp = stem.with_name(stem.name + ".tmp.zip")
        self.model.save(tmp)
        os.replace(tmp, stem.with_suffix(".zip"))
        state = {
            "num_timesteps": steps,
            "ppo_wall_s": self.wall_offset + time.perf_counter() - self._start,
            "curriculum": None if self.curriculum is None else self.curriculum.state_dict(),
            "evaluation": None if self.evaluation is None else self.evaluation.state_dict(),
        }
        tmp_json = stem.with_name(stem.name + ".tmp.json")
        tmp_json.write_text(json.dumps(state, indent=2))
        os.replace(tmp_json, stem.with_suffix(".json"))
        self.last_save_step = steps
        self._prune()
        if self.verbose >= 1:
            print(f"saved checkpoint {stem.with_suffix('.zip')}")
        return stem.with_suffix(".zip")

    def _prune(self) -> None:
        for zip_path, json_path, _ in _checkpoints(self.save_path)[: -self.keep]:
            zip_path.unlink(missing_ok=True)
            json_path.unlink(missing_ok=True)


def _updates_begun(model: Any) -> int:
    """Updates begun (DPOMHPPO counts them at the start of ``train()``; ``_n_updates`` grows only
    after each epoch, so an interrupt in the first epoch would look like one before the update)."""
    return int(getattr(model, "updates_begun", getattr(model, "_n_updates", 0)))


def _checkpoints(folder: Path) -> list[tuple[Path, Path, int]]:
    """Complete checkpoints in ``folder``, oldest first: ``(zip, json, num_timesteps)``."""
    found = []
    for json_path in folder.glob(f"{_PREFIX}_*_steps.json"):
        zip_path = json_path.with_suffix(".zip")
        try:
            steps = int(json_path.stem[len(_PREFIX) + 1 : -len("_steps")])
        except ValueError:
            continue
        if zip_path.is_file():
            found.append((zip_path, json_path, steps))
    return sorted(found, key=lambda c: c[2])


def list_checkpoints(run_dir: str | Path) -> list[tuple[Path, int]]:
    """Every complete checkpoint of a run directory (model and state both written), oldest first.

    :param run_dir: the run directory.
    :return: ``[(zip path, num_timesteps), ...]``; empty if there is none.
    """
    return [(zip_path, steps) for zip_path, _, steps in _checkpoints(Path(run_dir) / "checkpoints")]


def find_last_checkpoint(run_dir: str | Path) -> tuple[Path, dict[str, Any]] | None:
    """The newest complete checkpoint of a run directory.

    :param run_dir: the run directory.
    :return: ``(zip path, state)`` or None if there is none.
    """
    found = _checkpoints(Path(run_dir) / "checkpoints")
    if not found:
        return None
    zip_path, json_path, _ = found[-1]
    return zip_path, json.loads(json_path.read_text())


def run_dir_for(log_folder: str | Path, algo: str, env_id: str, seed: int) -> Path:
    """``<log_folder>/<algo>/<env_id>_<seed>``.

    :param log_folder: root of the logs.
    :param algo: algorithm name.
    :param env_id: env id (normalised to ``usv_hunt-NvM``).
    :param seed: run seed.
    """
    return Path(log_folder) / algo / f"{canonical_env_id(env_id)}_{seed}"


# ---------------------------------------------------------------------------------- training
def _resolve_hyperparams(
    spec: AlgoSpec,
    algo: str,
    env_id: str,
    conf: str | Path | None,
    n_timesteps: int | None,
    env_kwargs: Mapping[str, Any] | None,
    hyperparams: Mapping[str, Any] | None,
    policy_kwargs: Mapping[str, Any] | None,
    saved: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """YAML (or the saved run config) < algo spec < ``hyperparams`` < ``env_kwargs`` < ``policy_kwargs``."""
    layers: dict[str, Any] = {}
    if saved is None and spec.policy_kwargs:
        layers = merge_hyperparams(layers, {"policy_kwargs": to_plain(dict(spec.policy_kwargs))})
    layers = merge_hyperparams(layers, to_plain(dict(hyperparams or {})))
    if env_kwargs:
        layers = merge_hyperparams(layers, {"env_kwargs": to_plain(dict(env_kwargs))})
    if policy_kwargs:
        layers = merge_hyperparams(layers, {"policy_kwargs": to_plain(dict(policy_kwargs))})
    if n_timesteps is not None:
        layers["n_timesteps"] = int(n_timesteps)
    if saved is None:
        if conf is None:  # an algo's own file, else its spec's (the variants share dpomh.yml)
            conf = default_conf_path(algo) if (CONF_DIR / f"{algo}.yml").is_file() else default_conf_path(spec.conf)
        hp = load_hyperparams(conf, env_id, algo=algo, overrides=layers)
        _check_defining_keys(spec, algo, hp)
        _place_grid_sets(hp, env_id)
        return hp
    hp = validate_hyperparams(merge_hyperparams(saved, layers), env_id)
    # A grid encoder saved without the world's ranges (before they were passed) differs from today's.
    _place_grid_sets(hp, env_id)
    # Normalise the saved copy too, so that a key this version added (with its default) is no change.
    saved = validate_hyperparams(saved, env_id)
    changed = sorted(k for k in set(hp) | set(saved) if k != "n_timesteps" and hp.get(k) != saved.get(k))
    if changed:
        raise ValueError(
            f"--resume: {changed} differ from the run's config.yml; a resumed run keeps its hyperparameters "
            "(only n_timesteps may change). Start a new run (another --seed or --log-folder) instead."
        )
    return hp


def _place_grid_sets(hp: dict[str, Any], env_id: str) -> None:
    """Give an encoder that places set rows in metres (hist, minimap, relational) the world's ranges.

    The rows are positions divided by the world's ``d_comm`` / ``d_obs``; without ``sets`` these
    encoders multiply by the defaults', so another range would misplace every row. Worlds at the
    default ranges are left as they were (their configs do not change).
    """
    policy_kwargs = hp.get("policy_kwargs") or {}
    name = policy_kwargs.get("features_extractor_class")
    cls = resolve_name(name) if isinstance(name, str) else name
    if not (isinstance(cls, type) and issubclass(cls, (SetGridExtractor, RelationalFEBExtractor))):
        return
    config = HuntConfig.from_scenario(env_id, **hp.get("env_kwargs", {}))
    world = hunt_set_geometry(config)
    if world == HUNT_SET_GEOMETRY:
        return
    extractor_kwargs = policy_kwargs.setdefault("features_extractor_kwargs", {})
    sets = dict(extractor_kwargs.get("sets") or {})
    for key in ("friends", "evaders", *(("evader_memory",) if config.evader_memory else ())):
        sets.setdefault(key, list(world[key]))  # what the caller gave wins
    extractor_kwargs["sets"] = sets


#: ``policy_kwargs`` keys whose algo-spec value is what the method is: ``il`` with a centralised
#: critic would be ``dpomh`` under another name (a ``--hyperparams`` meant for all methods of a sweep).
DEFINING_KEYS: tuple[str, ...] = ("centralised_critic", "features_extractor_class")


def _check_defining_keys(spec: AlgoSpec, algo: str, hp: Mapping[str, Any]) -> None:
    given = hp.get("policy_kwargs") or {}
    for key in DEFINING_KEYS:
        if key in spec.policy_kwargs and not _same_object(given.get(key), spec.policy_kwargs[key]):
            defined = to_plain(spec.policy_kwargs[key])
            raise ValueError(
                f"policy_kwargs.{key}={given.get(key)!r}: {algo} is defined by {key}={defined!r}; "
                "leave it out of the overrides (or register another algo)"
            )


def resolve_hyperparams(
    algo: str,
    env_id: str,
    conf: str | Path | None = None,
    n_timesteps: int | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    policy_kwargs: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The hyperparameters :func:`train` would use for a fresh run (plain, YAML-serialisable).

    Precedence, lowest first: the YAML (``default`` then the env id's section), the algo spec's
    ``policy_kwargs``, ``hyperparams``, ``env_kwargs``, ``policy_kwargs``, ``n_timesteps``.

    :param algo: registry name.
    :param env_id: ``usv_hunt-NvM``.
    :param conf: YAML file; None: the algo's default file.
    :param n_timesteps: total timesteps override.
    :param env_kwargs: HuntConfig overrides.
    :param hyperparams: hyperparameter overrides.
    :param policy_kwargs: policy_kwargs overrides.
    :return: validated hyperparameters (pass them through :func:`~usvhunt_sb3.zoo.algo_kwargs` to build).
    :raises ValueError: on an unknown algo or bad hyperparameters.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; registered: {sorted(ALGOS)}")
    return _resolve_hyperparams(
        ALGOS[algo], algo, canonical_env_id(env_id), conf, n_timesteps, env_kwargs, hyperparams, policy_kwargs, None
    )


def train(
    algo: str = "dpomh",
    env_id: str = "usv_hunt-12v6",
    conf: str | Path | None = None,
    n_timesteps: int | None = None,
    seed: int = 0,
    log_folder: str | Path = "logs",
    tensorboard_log: str | Path | None = None,
    eval_freq: int = 0,
    eval_episodes: int | None = None,
    eval_seed_base: int | None = None,
    save_freq: int | None = None,
    keep_checkpoints: int = 3,
    resume: bool = False,
    progress: bool = False,
    env_kwargs: Mapping[str, Any] | None = None,
    hyperparams: Mapping[str, Any] | None = None,
    policy_kwargs: Mapping[str, Any] | None = None,
    verbose: int = 0,
    device: str = "auto",
    num_threads: int | None = None,
    callback: BaseCallback | Sequence[BaseCallback] | None = None,
    command: str | None = None,
    init_from: str | Path | None = None,
) -> tuple[BaseAlgorithm, Path]:
    """Train an algorithm of :data:`ALGOS` on a hunting scenario; see the module docstring.

    :param algo: registry name (``dpomh``, ``il``, ...).
    :param env_id: ``usv_hunt-NvM`` (or ``NvM``).
    :param conf: hyperparameter YAML; None: ``zoo_configs/<algo conf>.yml``.
    :param n_timesteps: total timesteps (over all slots); None: the YAML's.
    :param seed: seed of the model and of the world copies (``seed + k``); names the run directory.
    :param log_folder: root of the run directories.
    :param tensorboard_log: TensorBoard folder; None: ``<run_dir>/tb``; ``""``: no TensorBoard.
    :param eval_freq: timesteps between full-difficulty evaluations (``eval/*`` scalars,
        ``best_model.zip``); 0 disables them.
    :param eval_episodes: episodes per evaluation; None: the resumed run's, else 5. A resumed run
        keeps its count (a best score is compared only with scores of the same episodes).
    :param eval_seed_base: seed of the first of them; None: the validation block
        :data:`~usvhunt_sb3.evaluation.VALIDATION_SEED_BASE`, apart from the test seeds
        ``10_000 + k`` of :func:`~usvhunt_sb3.evaluation.evaluate`. A resumed run keeps its own.
    :param save_freq: timesteps between checkpoints; None: a tenth of ``n_timesteps`` (at least one
        rollout); <= 0: only at the end and on Ctrl-C.
    :param keep_checkpoints: checkpoints kept.
    :param resume: continue from the run directory's last checkpoint (fresh start if there is none).
    :param progress: show SB3's progress bar (tqdm + rich).
    :param env_kwargs: HuntConfig overrides (merged over the YAML's ``env_kwargs``).
    :param hyperparams: hyperparameter overrides (merged over the YAML, see :mod:`usvhunt_sb3.zoo`).
    :param policy_kwargs: policy_kwargs overrides applied last (after the algo spec's).
    :param verbose: SB3 verbosity (1: print the training tables and checkpoints).
    :param device: torch device.
    :param num_threads: torch CPU threads (``torch.set_num_threads``); None leaves torch's default. With
        these small networks 1 thread is often fastest, and far faster on a loaded machine.
    :param callback: extra SB3 callback(s), run after the built-in ones.
    :param command: command line recorded in ``config.yml`` (the CLI passes its own).
    :param init_from: start a new run from these weights (a saved model, a run directory, or
        ``"pretrained"`` for the shipped policy) instead of a fresh network: fine-tuning, e.g. with
        other ``env_kwargs``. The network must have the same architecture (the YAML's
        ``policy_kwargs``); the ``pretrain`` warm start is skipped unless it sets ``on_init: true``
        (then it runs on these weights: with ``steps: 0``, DAgger rounds on the loaded policy's own
        play); the optimiser starts afresh. A resumed run continues from its checkpoint and ignores it.
    :return: ``(model, run_dir)``.
    :raises ValueError: on an unknown algo or bad hyperparameters.
    :raises FileExistsError: if the run directory holds a run and ``resume`` is False.
    :raises FileNotFoundError: if ``init_from`` names no checkpoint.
    :raises TrainingInterrupted: on Ctrl-C, after saving a checkpoint.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; registered: {sorted(ALGOS)}")
    check_device(device)
    init_path = None if init_from is None else resolve_checkpoint(init_from)
    if conf is not None:  # a bundled recipe by name (dpomh_tuned) or as the checkout names it
        conf = resolve_conf_path(conf)
    spec = ALGOS[algo]
    if num_threads is not None and num_threads > 0:
        th.set_num_threads(int(num_threads))
    env_id = canonical_env_id(env_id)
    run_dir = run_dir_for(log_folder, algo, env_id, seed)
    config_path = run_dir / "config.yml"
    last = find_last_checkpoint(run_dir) if resume else None
    if not resume and run_dir.exists() and any(run_dir.iterdir()):
        raise FileExistsError(
            f"run directory {str(run_dir)!r} already holds a run; pass --resume to continue it, "
            "or choose another --seed or --log-folder"
        )
    saved = None
    # A warm start (done, or interrupted) was made with the saved hyperparameters: hold them too.
    warm = (run_dir / "pretrained.zip").is_file() or (run_dir / _PRETRAIN_STATE / "state.pt").is_file()
    if last is not None or (resume and warm and config_path.is_file()):
        if not config_path.is_file():
            raise FileNotFoundError(f"cannot resume: {config_path} is missing")
        saved = yaml.safe_load(config_path.read_text())["hyperparams"]
    elif resume and verbose >= 1:
        print(f"--resume: no checkpoint in {run_dir}, starting a fresh run")
    recorded, recorded_conf = None, None
    if resume and config_path.is_file():
        old_record = yaml.safe_load(config_path.read_text()) or {}
        recorded, recorded_conf = old_record.get("init_from"), old_record.get("conf")
    if (
        saved is not None
        and conf is not None
        and (recorded_conf is None or Path(conf).resolve() != Path(recorded_conf).resolve())
    ):
        # The saved hyperparameters win; another file would be recorded beside them, unread.
        raise ValueError(
            f"--resume: the run was configured from {recorded_conf or 'its algo default file'}, not {conf}; "
            "resume without --conf (the run keeps its config.yml)"
        )
    if last is not None:
        if init_path is not None and (not recorded or Path(recorded).resolve() != init_path.resolve()):
            raise ValueError(
                f"--resume: the run started from {'--init-from ' + str(recorded) if recorded else 'its own weights'}, "
                f"not {init_path}; resume without --init-from"
            )
        init_path = None  # the checkpoint holds the weights; the record keeps where they started from
    elif recorded:
        # Stopped before its first checkpoint: start again from the same weights.
        if init_path is None:
            init_path = resolve_checkpoint(recorded)
        elif Path(recorded).resolve() != init_path.resolve():
            raise ValueError(f"--resume: the run started from --init-from {recorded}, not {init_path}")
    elif saved is not None and init_path is not None:
        # Its own warm start is done (or under way): --init-from would replace it without a word.
        raise ValueError(
            f"--resume: the run started without --init-from (its warm start is in {run_dir}); "
            f"resume without --init-from {init_path}, or start a new run"
        )
    hp = _resolve_hyperparams(spec, algo, env_id, conf, n_timesteps, env_kwargs, hyperparams, policy_kwargs, saved)
    hunt_config = HuntConfig.from_scenario(env_id, **hp.get("env_kwargs", {}))
    if saved is not None:
        _keep_recorded_teacher(hp, yaml.safe_load(config_path.read_text()) or {}, verbose)

    tb_dir: str | None = str(run_dir / "tb") if tensorboard_log is None else (str(tensorboard_log) or None)
    # One TensorBoard run per run directory; a shared folder needs distinguishable names.
    tb_name = algo if tensorboard_log is None else f"{algo}_{env_id}_{seed}"
    n_envs = hp.get("n_envs", 1)
    n_timesteps_total = hp["n_timesteps"]
    if last is None:
        # Built (and --init-from loaded) before anything is written: a value that only the
        # constructors check must not leave a config.yml that blocks the corrected command.
        venv = _guarded(make_vec_env(hunt_config, n_envs=n_envs, seed=seed), hunt_config, hp)
        model = _build_model(algo, venv, hp, seed=seed, tensorboard_log=tb_dir, verbose=verbose, device=device)
        pretrain_section = hp.get("pretrain")
        on_init = pretrain_section is not None and bool(pretrain_section.get("on_init", False))
        if init_path is not None:
            try:
                _init_weights(model, init_path, verbose, warm_start=on_init)
            except BaseException:
                venv.close()
                raise
    run_dir.mkdir(parents=True, exist_ok=True)
    record = {
        "algo": algo,
        "env_id": env_id,
        "seed": seed,
        # Absolute: a resume from another working directory must find (and compare) the same files.
        "conf": (recorded_conf if saved is not None else None if conf is None else str(Path(conf).absolute())),
        "version": __version__,
        "command": command,
        "init_from": recorded if init_path is None else str(init_path.absolute()),
        "hyperparams": hp,
        "hunt_config": hunt_config.to_dict(),
    }
    if uses_teacher(hp) or hp.get("pretrain") is not None:
        from .policies.scripted import HeuristicPolicy

        # Every parameter of the teacher, defaults included: a later default does not rewrite the record.
        record["teacher_params"] = HeuristicPolicy(hunt_config, **hp.get("teacher_kwargs", {})).params
    pretrain_teacher = (hp.get("pretrain") or {}).get("teacher")
    if (uses_teacher(hp) or pretrain_teacher == "bc_teacher") and (
        hp.get("teacher_model") is not None or hp.get("teacher_guard") is not None
    ):
        record["bc_teacher"] = _bc_teacher_record(hp)
    config_path.write_text(yaml.safe_dump(to_plain(record), sort_keys=False))

    if last is None:
        state: dict[str, Any] = {}
        if pretrain_section is not None and (init_path is None or on_init):
            _pretrain(model, hunt_config, venv, hp, run_dir, seed, progress, verbose)
    else:
        zip_path, state = last
        steps = int(state["num_timesteps"])
        # Fresh episodes rather than a replay of the first run's: offset the seeds by the step count,
        # above 2**20 to stay clear of the evaluation seeds (10_000 + k).
        resume_seed = seed + _RESUME_SEED_OFFSET + steps
        venv = _guarded(make_vec_env(hunt_config, n_envs=n_envs, seed=resume_seed), hunt_config, hp)
        model = spec.cls.load(zip_path, env=venv, device=device, tensorboard_log=tb_dir, verbose=verbose)
        model.set_random_seed(resume_seed)
        if verbose >= 1:
            print(f"resuming {run_dir} from {zip_path.name} ({model.num_timesteps} timesteps)")

    if uses_teacher(hp) and hasattr(model, "set_teacher"):
        # The teacher is not saved with the model: a resumed run gets a fresh one.
        model.set_teacher(make_bc_teacher(hp, hunt_config))
    curriculum = None
    if hp.get("curriculum") is not None:
        curriculum = CurriculumCallback(**{"verbose": verbose, **hp["curriculum"]})
        if state.get("curriculum"):
            # The callback resumes from ``model.curriculum_state`` at training start; the worlds get the
            # saved d now, so that the reset in learn() already starts their episodes at it.
            model.curriculum_state = state["curriculum"]
            venv.env_method("set_difficulty", float(state["curriculum"]["difficulty"]))
    evaluation = None
    if eval_freq and eval_freq > 0:
        evaluation = HuntEvalCallback(
            hunt_config,
            eval_freq,
            episodes=5 if eval_episodes is None else eval_episodes,
            best_model_path=run_dir / "best_model.zip",
            verbose=verbose,
            seed_base=VALIDATION_SEED_BASE if eval_seed_base is None else eval_seed_base,
            wrap=_rules_of(hp),
        )
        if state.get("evaluation"):
            evaluation.load_state_dict(state["evaluation"])
            if eval_episodes is not None and eval_episodes != evaluation.episodes:
                raise ValueError(
                    f"eval_episodes={eval_episodes}: this run's best model was scored on {evaluation.episodes} "
                    "episodes; resume without it (or with that value), or start a new run"
                )
            if eval_seed_base is not None and eval_seed_base != evaluation.seed_base:
                raise ValueError(
                    f"eval_seed_base={eval_seed_base}: this run's best model was scored on seeds from "
                    f"{evaluation.seed_base}; resume without it (or with that value), or start a new run"
                )
    rollout = model.n_steps * venv.num_envs
    if save_freq is None:
        save_freq = max(rollout, n_timesteps_total // 10)
    checkpoint = CheckpointCallback(
        run_dir / "checkpoints",
        save_freq,
        keep=keep_checkpoints,
        curriculum=curriculum,
        evaluation=evaluation,
        verbose=verbose,
    )
    if last is not None:
        checkpoint.last_save_step = model.num_timesteps
        checkpoint.wall_offset = float(last[1].get("ppo_wall_s") or 0.0)  # older checkpoints lack it
    # Order matters at rollout start: the curriculum sets d, evaluation updates the best score,
    # then the checkpoint saves both.
    callbacks: list[BaseCallback] = [
        c for c in (curriculum, HuntMetricsCallback(), evaluation, checkpoint) if c is not None
    ]
    if isinstance(callback, BaseCallback):
        callbacks.append(callback)
    elif callback is not None:
        callbacks.extend(callback)
    bar = ProgressBarCallback() if progress else None
    if bar is not None:
        callbacks.append(bar)

    remaining = n_timesteps_total - model.num_timesteps
    if remaining <= 0:
        if verbose >= 1:
            print(f"{run_dir}: already trained for {model.num_timesteps} >= {n_timesteps_total} timesteps")
        if evaluation is not None and model.num_timesteps > evaluation.last_eval_step:
            # The final evaluation was cut short: learn(0) runs the callbacks' training end only.
            model.learn(0, callback=CallbackList(callbacks), tb_log_name=tb_name, reset_num_timesteps=False)
        # model.zip is the model returned: a longer run interrupted since left a later checkpoint.
        if saved_data_json(run_dir / "model.zip").get("num_timesteps") != model.num_timesteps:  # {} if missing
            model.save(run_dir / "model.zip")
        return model, run_dir
    try:
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(callbacks),
            tb_log_name=tb_name,
            reset_num_timesteps=last is None,
            progress_bar=False,
        )
    except KeyboardInterrupt:
        if bar is not None and getattr(bar, "pbar", None) is not None:
            bar.pbar.close()
        path = checkpoint.save_interrupted()
        _close_logger(model)
        raise TrainingInterrupted(run_dir, path, int(model.num_timesteps)) from None
    model.save(run_dir / "model.zip")
    _close_logger(model)
    return model, run_dir


def check_device(device: str) -> None:
    """Refuse a device string torch does not know (``"auto"`` is SB3's choice).

    :param device: ``"auto"``, ``"cpu"``, ``"cuda"``, ``"cuda:0"``, ...
    :raises ValueError: naming the value.
    """
    if device == "auto" or isinstance(device, th.device):
        return
    try:
        th.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"{device!r} is not a torch device (auto, cpu, cuda, cuda:0, ...)") from None


def check_model_builds(algo: str, env_id: str, hp: Mapping[str, Any]) -> None:
    """Build, and drop, the model that ``hp`` describes on one world of ``env_id``: the values that
    only the constructors check (a layer width of 0, an extractor's keyword) fail here, not after
    other runs of a sweep have trained.

    :param algo: registry name.
    :param env_id: ``usv_hunt-NvM``.
    :param hp: resolved hyperparameters (:func:`resolve_hyperparams`).
    :raises ValueError: with the constructor's message and the ``policy_kwargs`` given.
    """
    config = HuntConfig.from_scenario(env_id, **hp.get("env_kwargs", {}))
    venv = make_vec_env(config, n_envs=1, seed=0, monitor=False)
    _build_model(algo, venv, hp, seed=0, verbose=0, device="cpu")
    venv.close()


def _build_model(algo: str, venv: Any, hp: Mapping[str, Any], **kwargs: Any) -> BaseAlgorithm:
    """The registry's model on ``venv``; a constructor error becomes a ValueError naming the
    hyperparameters, and ``venv`` is closed then.

    :raises ValueError: with the constructor's message and the ``policy_kwargs`` given.
    """
    try:
        model_kwargs = algo_kwargs(hp)
        return ALGOS[algo].cls(env=venv, **kwargs, **model_kwargs)
    except (TypeError, ValueError, RuntimeError, AttributeError) as err:
        venv.close()
        raise ValueError(
            f"{algo} does not build with these hyperparameters ({type(err).__name__}: {err}); "
            f"policy_kwargs: {hp.get('policy_kwargs', {})}"
        ) from None


def _pretrain(
    model: BaseAlgorithm,
    hunt_config: HuntConfig,
    venv: Any,
    hp: Mapping[str, Any],
    run_dir: Path,
    seed: int,
    progress: bool,
    verbose: int,
) -> None:
    """Warm start (``pretrain`` section, teacher ``teacher_kwargs``): reuse ``pretrained.zip`` of an
    interrupted run, else clone (resuming an interrupted clone from ``pretrain_state/``)."""
    from .imitation import pretrain

    saved, report, state_dir = run_dir / "pretrained.zip", run_dir / "pretrain.json", run_dir / _PRETRAIN_STATE
    if saved.is_file() and report.is_file():
        # A fresh start after a crash before the first checkpoint: the warm start is already done.
        model.set_parameters(str(saved), exact_match=True, device=model.device)
        shutil.rmtree(state_dir, ignore_errors=True)
        if verbose >= 1:
            print(f"pretrain: reusing {saved}")
        return
    expert, expert_record = None, None
    if hp["pretrain"].get("teacher") == "bc_teacher":
        # DAgger towards the bc_coef term's teacher (validate_hyperparams made sure it has teacher_model).
        expert, expert_record = make_bc_teacher(hp, hunt_config), _bc_teacher_record(hp)
    try:
        result = pretrain(
            model,
            hunt_config,
            venv,
            seed=seed,
            progress=progress,
            verbose=verbose,
            state_dir=state_dir,
            teacher_kwargs=hp.get("teacher_kwargs"),
            expert=expert,
            expert_record=expert_record,
            **hp["pretrain"],
        )
    except KeyboardInterrupt:
        raise TrainingInterrupted(run_dir, state_dir, 0, warm_start=True) from None
    model.save(saved)
    report.write_text(json.dumps(to_plain(result), indent=2))
    shutil.rmtree(state_dir, ignore_errors=True)  # every recording: hundreds of MB at 12v6
    if verbose >= 1:
        print(
            f"pretrain: {result['env_steps']} teacher/DAgger transitions in {result['wall_time_s']:.0f} s "
            f"(not counted in num_timesteps); saved {saved}"
        )


def _guarded(venv: Any, config: HuntConfig, hp: Mapping[str, Any]) -> Any:
    """``venv`` with the hunt handover (``action_handover``) and the separation guard (``action_guard``)
    in the loop if the hyperparameters ask for them; the guard outside, on the policy's actions only."""
    if hp.get("action_handover") is not None:
        from .policies.handover import HandoverVecEnv

        venv = HandoverVecEnv(venv, config, hp["action_handover"])
    guard = hp.get("action_guard")
    if guard is None:
        return venv
    from .policies.guard import ActionGuardVecEnv

    return ActionGuardVecEnv(venv, config, guard["separation"], guard["horizon"], guard["sparse"])


def _rules_of(hp: Mapping[str, Any]) -> Callable[[BaseAlgorithm, HuntConfig], Any] | None:
    """The ``action_guard`` and ``action_handover`` of a run as a wrapper of a model, for the
    evaluations during training: they play the fleet that steps in the training worlds
    (:func:`_guarded`: the guard on the policy's actions, then the handover), not the bare policy."""
    guard, handover = hp.get("action_guard"), hp.get("action_handover")
    if guard is None and handover is None:
        return None

    def wrap(model: BaseAlgorithm, config: HuntConfig) -> Any:
        player: Any = model
        if guard is not None:
            from .policies.guard import add_separation_guard

            player = add_separation_guard(player, config, guard["separation"], guard["horizon"], guard["sparse"])
        if handover is not None:
            from .policies.handover import add_hunt_handover

            player = add_hunt_handover(player, config, handover)
        return player

    return wrap


def recorded_teacher(record: Mapping[str, Any], hp: Mapping[str, Any]) -> tuple[dict[str, float], dict[str, float]]:
    """The heuristic teacher a run recorded, and the one its hyperparameters give today.

    ``teacher_kwargs`` holds only the parameters a run set; the rest are ``HeuristicPolicy``'s defaults
    of the day, which change between versions (``join_weight`` 150 -> 0 on 2026-12-18).

    :param record: the run's saved ``config.yml`` (its ``teacher_params``: every parameter).
    :param hp: the run's hyperparameters.
    :return: ``(recorded, today)`` parameter dicts; both empty where the run has no heuristic teacher
        (a model teacher has no such parameters) or its record names none (an older version's).
    """
    recorded = record.get("teacher_params")
    heuristic = (uses_teacher(hp) and hp.get("teacher_model") is None) or hp.get("pretrain") is not None
    if not isinstance(recorded, Mapping) or not heuristic:
        return {}, {}
    from .policies.scripted import HeuristicPolicy

    kept = HeuristicPolicy.complete_params(recorded)
    return kept, HeuristicPolicy(HuntConfig(), **hp.get("teacher_kwargs", {})).params


def _keep_recorded_teacher(hp: dict[str, Any], record: Mapping[str, Any], verbose: int) -> None:
    """Give a resumed run the teacher its ``config.yml`` recorded (:func:`recorded_teacher`).

    A run resumed after a change of ``HeuristicPolicy``'s defaults keeps the teacher it started with,
    instead of continuing with another one.

    :param hp: the resumed run's hyperparameters; ``teacher_kwargs`` is replaced in place.
    :param record: the run's saved ``config.yml``.
    :param verbose: 1 or more: say which recorded parameters differ from today's defaults.
    """
    kept, today = recorded_teacher(record, hp)
    if not kept:
        return
    changed = [f"{k} {kept[k]:g} (today's default {today[k]:g})" for k in sorted(kept) if kept[k] != today.get(k)]
    if changed and verbose >= 1:
        print(f"--resume: the teacher keeps the parameters the run started with: {', '.join(changed)}")
    hp["teacher_kwargs"] = {k: float(v) for k, v in kept.items()}


def _bc_teacher_record(hp: Mapping[str, Any]) -> dict[str, Any]:
    """What the ``bc_coef`` term's teacher is: its model's path and SHA-256, the guard, the handover."""
    import hashlib

    # (teacher_handover needs teacher_model, so it is recorded here too)
    teacher = "heuristic" if hp.get("teacher_model") is None else resolve_checkpoint(hp["teacher_model"])
    digest = None if teacher == "heuristic" else hashlib.sha256(Path(teacher).read_bytes()).hexdigest()
    record = {"model": str(teacher), "sha256": digest, "guard": hp.get("teacher_guard")}
    if hp.get("teacher_handover") is not None:
        record["handover"] = hp["teacher_handover"]
    return record


def make_bc_teacher(hp: Mapping[str, Any], config: HuntConfig) -> Any:
    """The teacher of the ``bc_coef`` term that validated hyperparameters ask for.

    The heuristic with ``teacher_kwargs`` or, with ``teacher_model``, that saved model's deterministic
    actions (:class:`~usvhunt_sb3.algos.dpomh.teacher.ModelTeacher`); with ``teacher_guard``, either
    one with the separation guard of :mod:`usvhunt_sb3.policies.guard` on its actions; with
    ``teacher_handover`` K, the model's labels with the hunt handed over to the heuristic
    (``teacher_kwargs``) where a USV sees an evader and fewer than K friends
    (:func:`~usvhunt_sb3.policies.handover.add_hunt_handover`).

    :param hp: validated hyperparameters.
    :param config: the training world.
    :return: a batched callable ``teacher(actor_obs, episode_start=...)`` with ``reset()``.
    """
    from .policies.guard import add_separation_guard
    from .policies.scripted import HeuristicPolicy

    guard = hp.get("teacher_guard")
    if hp.get("teacher_model") is not None:
        from .algos.dpomh.teacher import ModelTeacher
        from .evaluation import load_model

        teacher = ModelTeacher(load_model(resolve_checkpoint(hp["teacher_model"]), config, device="cpu"), config, guard)
        if hp.get("teacher_handover") is None:
            return teacher
        from .policies.handover import add_hunt_handover

        to = HeuristicPolicy(config, **hp.get("teacher_kwargs", {}))
        return add_hunt_handover(teacher, config, hp["teacher_handover"], to)
    teacher = HeuristicPolicy(config, **hp.get("teacher_kwargs", {}))
    return teacher if guard is None else add_separation_guard(teacher, config, guard)


def _init_weights(model: BaseAlgorithm, path: Path, verbose: int, warm_start: bool = False) -> None:
    """Load a saved policy's weights (and its log-std and running statistics) into a new model."""
    from stable_baselines3.common.save_util import load_from_zip_file

    try:
        # The policy's tensors only, all of them: the new run's optimiser starts afresh (an exported
        # policy, usvhunt_sb3.pretrained, has no optimiser state anyway).
        _, params, _ = load_from_zip_file(str(path), device=model.device)
        model.policy.load_state_dict(_widen_for_counts(params["policy"], model.policy, verbose))
    except (RuntimeError, ValueError, KeyError, TypeError) as err:
        raise ValueError(
            f"init_from: the network of {str(path)!r} does not fit this run's (same algo and "
            f"policy_kwargs needed): {str(err).splitlines()[0]}"
        ) from err
    if verbose >= 1:
        print(f"init_from: weights of {path} ({'then the warm start' if warm_start else 'no warm start'})")


def _widen_for_counts(saved: dict[str, Any], policy: Any, verbose: int = 0) -> dict[str, Any]:
    """Fit weights saved without ``use_count`` to a network with it: the count columns start at zero.

    The first pre-RNN layer of each FEB encoder reads the extractor's features; a network built with
    ``features_extractor_kwargs.use_count`` has one more column per set. Its other columns take the
    saved weights, the new ones zeros, so the new network starts as the saved policy and can learn
    to read the counts. Anything else is returned unchanged (``load_state_dict`` then judges it).

    :param saved: the saved policy's state dict.
    :param policy: the new run's policy.
    :param verbose: print what was widened when >= 1.
    :return: the state dict to load.
    """
    from .algos.dpomh.policies import PreRNNEncoder
    from .extractors.feb import FEBExtractor

    state = policy.state_dict()
    out = dict(saved)
    for name, module in policy.named_modules(remove_duplicate=False):
        if not (isinstance(module, PreRNNEncoder) and isinstance(module.extractor, FEBExtractor)):
            continue
        layout = module.extractor.layout
        if len(module.pre_rnn) == 0 or not any(part.endswith(".count") for part in layout):
            continue
        key = f"{name}.pre_rnn.0.weight"
        old, new = saved.get(key), state.get(key)
        # Columns in the order of the layout (ascending), without the counts: the saved layout.
        keep = [i for part, cols in layout.items() if not part.endswith(".count") for i in range(cols.start, cols.stop)]
        if old is None or new is None or tuple(old.shape) != (new.shape[0], len(keep)):
            continue
        widened = new.new_zeros(new.shape)
        widened[:, keep] = old.to(new.dtype)
        out[key] = widened
        if verbose >= 1:
            print(f"init_from: {key} widened from {len(keep)} to {new.shape[1]} columns (counts start at 0)")
    return out


def _close_logger(model: BaseAlgorithm) -> None:
    """Flush and close the TensorBoard writer (a later ``learn()`` configures a new logger)."""
    logger = getattr(model, "_logger", None)
    if logger is not None:
        logger.close()


# ---------------------------------------------------------------------------------- CLI
def _run_dir_layout() -> str:
    """The module docstring's run-directory table, for ``--help`` (the README points there)."""
    doc = __doc__ or ""
    start = doc.find("Run directory")
    end = doc.find("Step counts", start)
    if start < 0 or end < 0:
        return ""
    lines = []
    for line in doc[start:end].rstrip().splitlines():
        if set(line.strip()) == {"=", " "}:
            continue  # the reST table's rules
        width = 38  # the first column of the table, rules included
        name, text = line[:width].replace("``", "").strip(), line[width:].replace("``", "").strip()
        lines.append(f"  {name:<34}{text}" if text else line.replace("``", ""))
    return "\n".join(lines) + "\n"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m usvhunt_sb3.train",
        description="Train DPOMH-PPO (or a registered variant) on a USV hunting scenario.",
        epilog=_run_dir_layout(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--algo", default="dpomh", choices=sorted(ALGOS), help="algorithm (default: dpomh)")
    p.add_argument("--env", default="usv_hunt-12v6", help="env id usv_hunt-NvM (default: usv_hunt-12v6)")
    p.add_argument(
        "--conf",
        "--conf-file",
        default=None,
        help="hyperparameter YAML, or a bundled one by name, e.g. dpomh_tuned (default: zoo_configs/dpomh.yml)",
    )
    p.add_argument("-n", "--n-timesteps", type=int, default=None, help="total timesteps over all slots")
    p.add_argument("--seed", type=int, default=0, help="seed (default: 0)")
    p.add_argument("-f", "--log-folder", default="logs", help="root of the run directories (default: logs)")
    p.add_argument("-tb", "--tensorboard-log", default=None, help="TensorBoard folder (default: <run_dir>/tb)")
    p.add_argument("--eval-freq", type=int, default=0, help="timesteps between evaluations (default: 0, off)")
    p.add_argument(
        "--eval-episodes", type=int, default=None, help="episodes per evaluation (default: 5; a resumed run's own)"
    )
    p.add_argument(
        "--eval-seed-base",
        type=int,
        default=None,
        help=f"seed of the first evaluation episode (default: {VALIDATION_SEED_BASE}, a validation block "
        "apart from the test seeds 10000+ that evaluate() and compare.py score on)",
    )
    p.add_argument("--save-freq", type=int, default=None, help="timesteps between checkpoints (default: 10%%)")
    p.add_argument("--keep-checkpoints", type=int, default=3, help="checkpoints kept (default: 3)")
    p.add_argument("--resume", action="store_true", help="continue from the run directory's last checkpoint")
    p.add_argument(
        "--init-from",
        default=None,
        metavar="PATH",
        help="start from these weights (a saved model, a run dir, or 'pretrained') instead of a fresh network",
    )
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True, help="progress bar")
    p.add_argument("--env-kwargs", nargs="+", default=[], metavar="KEY=VALUE", help="HuntConfig overrides")
    p.add_argument(
        "--hyperparams", nargs="+", default=[], metavar="KEY=VALUE", help="hyperparameter overrides (YAML values)"
    )
    p.add_argument("--device", default="auto", help="torch device (default: auto)")
    p.add_argument(
        "--num-threads",
        type=int,
        default=1,
        help="torch CPU threads (default: 1, fastest for these small networks on a busy CPU; -1 keeps torch's)",
    )
    p.add_argument("--verbose", type=int, default=1, help="SB3 verbosity (default: 1)")
    return p


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point.

    :param argv: arguments (default ``sys.argv[1:]``).
    :return: exit status (0, or 130 after Ctrl-C or SIGTERM, with a checkpoint saved).
    """
    parser = _parser()
    args = parser.parse_args(argv)
    # (flag, value, smallest allowed); None means the flag was not given
    for flag, value, low in (
        ("-n/--n-timesteps", args.n_timesteps, 1),
        ("--seed", args.seed, 0),
        ("--eval-freq", args.eval_freq, 0),
        ("--eval-episodes", args.eval_episodes, 1),
        ("--eval-seed-base", args.eval_seed_base, 0),
        ("--save-freq", args.save_freq, 1),
        ("--keep-checkpoints", args.keep_checkpoints, 1),
    ):
        if value is not None and value < low:
            parser.error(f"{flag} must be an integer >= {low}, got {value}")
    try:
        check_device(args.device)
    except ValueError as err:
        parser.error(f"--device: {err}")
    if str(args.device).startswith("cuda"):
        import torch

        if not torch.cuda.is_available():  # SB3 would fall back to the CPU without a word
            parser.error(f"--device {args.device}: no CUDA device is available here; use --device cpu or auto")
    if args.num_threads == 0 or args.num_threads < -1:
        parser.error(f"--num-threads must be -1 (torch's own) or an integer >= 1, got {args.num_threads}")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    # A scheduler's SIGTERM (preemption, `kill`) checkpoints like Ctrl-C, so --resume loses little.
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        env_kwargs = parse_overrides(args.env_kwargs)
        hyperparams = parse_overrides(args.hyperparams)
    except ValueError as err:
        parser.error(str(err))
    try:
        model, run_dir = train(
            algo=args.algo,
            env_id=args.env,
            conf=args.conf,
            n_timesteps=args.n_timesteps,
            seed=args.seed,
            log_folder=args.log_folder,
            tensorboard_log=args.tensorboard_log,
            eval_freq=args.eval_freq,
            eval_episodes=args.eval_episodes,
            eval_seed_base=args.eval_seed_base,
            save_freq=args.save_freq,
            keep_checkpoints=args.keep_checkpoints,
            resume=args.resume,
            progress=args.progress,
            env_kwargs=env_kwargs,
            hyperparams=hyperparams,
            verbose=args.verbose,
            device=args.device,
            num_threads=args.num_threads,
            command=shlex.join(["python", "-m", "usvhunt_sb3.train", *argv_list]),
            init_from=args.init_from,
        )
    except TrainingInterrupted as stop:
        where = "during the warm start" if stop.warm_start else f"at {stop.num_timesteps} timesteps"
        print(
            f"\ninterrupted {where}; checkpoint saved to {stop.checkpoint}\n"
            f"continue with: python -m usvhunt_sb3.train {shlex.join(argv_list)}"
            + ("" if "--resume" in argv_list else " --resume"),
            file=sys.stderr,
        )
        return 130
    except (ValueError, FileExistsError, FileNotFoundError, NotADirectoryError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"model saved to {run_dir / 'model.zip'} ({model.num_timesteps} timesteps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
