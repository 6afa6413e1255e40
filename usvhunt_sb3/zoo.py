"""Hyperparameters in rl-zoo3's YAML format, loaded safely.

A file (one per algorithm, ``zoo_configs/<algo>.yml``) maps env ids to sections::

    default:              # applies to every env id
      n_envs: 4
      policy_kwargs:
        activation_fn: torch.nn.ReLU
    usv_hunt-12v6:        # merged over ``default`` for this env id
      n_timesteps: !!float 5e6

Any ``usv_hunt-NvM`` without its own section uses ``default`` alone. Mapping-valued keys
(``policy_kwargs``, ``env_kwargs``, ``curriculum``, ``pretrain``) are merged one level deep: a section's key
replaces the default's key of the same name.

Unlike rl-zoo3 nothing is ``eval``'d: the file is read with :func:`yaml.safe_load`,
``policy_kwargs`` is a YAML mapping, and string values of keys ending in ``_class`` or ``_fn``
(at any depth of ``policy_kwargs``) are dotted names imported by :func:`resolve_name`, which only
accepts the modules in :data:`ALLOWED_MODULE_PREFIXES`. Learning rate and clip range accept
rl-zoo3's ``lin_<value>`` linear schedules.

Keys (all optional in a section; the merged result is validated):

======================  ==============================================================
``n_timesteps``         total environment steps, counted over all slots (>= 1)
``policy``              policy alias (``DPOMHPolicy``) or allow-listed dotted class name
``n_envs``              world copies; the VecEnv has ``n_envs * N`` slots (>= 1)
``policy_kwargs``       mapping passed to the policy
``n_steps``             steps per slot per rollout (>= 1)
``batch_size``          minibatch size; must divide ``n_steps * n_envs * N`` (>= 2)
``n_epochs``            optimisation epochs per rollout (>= 1)
``learning_rate``       > 0, or ``lin_<value>``
``gamma``               discount, in (0, 1]
``gae_lambda``          in [0, 1]
``clip_range``          > 0, or ``lin_<value>``
``clip_range_vf``       null, > 0, or ``lin_<value>``
``normalize_advantage`` bool
``ent_coef``            >= 0
``vf_coef``             >= 0
``max_grad_norm``       > 0
``target_kl``           null or > 0
``bc_coef``             >= 0 or ``lin_<value>``: weight of the behaviour-cloning term towards the
                        heuristic in PPO's loss (:class:`~usvhunt_sb3.algos.DPOMHPPO`; 0 = plain
                        PPO; ``lin_`` fades it linearly to 0 over the run)
``bc_metric``           ``mse`` (default) or ``heading_speed``: the error of that term
                        (:func:`~usvhunt_sb3.algos.dpomh.dpomh.bc_error`)
``bc_min_friends``      integer >= 0: that term weighs only the rows of USVs that see at least
                        this many friends (0, default: every row)
``bc_sparse_coef``      >= 0, only with ``bc_min_friends`` > 0: weight of a second teacher term on
                        the rows of USVs that see fewer friends (0, default: none)
``ppo_skip_failed``     bool (default true): PPO's policy terms skip the rows of failed USVs
``ppo_dropout``         bool (default true): dropout stays on in PPO's update (false: off there,
                        only the warm start's fits drop)
``teacher_kwargs``      keyword arguments of the teacher of ``bc_coef`` and ``pretrain``,
                        :class:`~usvhunt_sb3.policies.scripted.HeuristicPolicy` (numbers;
                        ``{}``: its defaults)
``teacher_model``       null (the heuristic) or a saved model's path, or ``pretrained``: its
                        deterministic actions teach the ``bc_coef`` term instead
                        (:class:`~usvhunt_sb3.algos.dpomh.teacher.ModelTeacher`; ``pretrain``
                        too with its ``teacher: bc_teacher``)
``teacher_guard``       null or > 0 (m): add the separation guard of
                        :mod:`usvhunt_sb3.policies.guard` to the ``bc_coef`` teacher's actions
``teacher_handover``    null or an integer K >= 1, with ``teacher_model``: where a USV sees an
                        evader and fewer than K friends, the heuristic (``teacher_kwargs``)
                        labels it instead of the model (:mod:`usvhunt_sb3.policies.handover`)
``action_guard``        null (off) or ``{separation: R, horizon: T, sparse: [R2, T2, K]}``: the
                        separation guard of :mod:`usvhunt_sb3.policies.guard` in the loop, on
                        every action the training worlds step with
                        (:class:`~usvhunt_sb3.policies.guard.ActionGuardVecEnv`; ``horizon`` 0
                        and ``sparse`` null by default)
``action_handover``     null (off) or an integer K >= 1: the hunt handover in the loop; a USV
                        that sees an evader and fewer than K friends steps with the default
                        heuristic's action (:class:`~usvhunt_sb3.policies.handover.HandoverVecEnv`;
                        inside the ``action_guard``, which acts on the policy's actions)
``env_kwargs``          :class:`~usvhunt_sb3.config.HuntConfig` overrides (not ``n_usvs`` /
                        ``n_evaders``: the env id fixes them)
``curriculum``          null (off) or keyword arguments of
                        :class:`~usvhunt_sb3.callbacks.CurriculumCallback`
``pretrain``            null (off) or settings of the warm start by behaviour cloning of
                        the heuristic (keys of :data:`usvhunt_sb3.imitation.PRETRAIN_DEFAULTS`);
                        ``teacher: bc_teacher``: of the ``bc_coef`` term's teacher instead
                        (``teacher_model``, ``teacher_guard``, ``teacher_handover``)
======================  ==============================================================
"""

from __future__ import annotations

import copy
import importlib
import inspect
import math
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from .config import HuntConfig, parse_scenario, refuse_owned_overrides

__all__ = [
    "ALLOWED_MODULE_PREFIXES",
    "CONF_DIR",
    "HYPERPARAM_KEYS",
    "algo_kwargs",
    "canonical_env_id",
    "default_conf_path",
    "load_hyperparams",
    "merge_hyperparams",
    "parse_overrides",
    "parse_schedule",
    "resolve_conf_path",
    "resolve_name",
    "resolve_policy_kwargs",
    "uses_teacher",
    "to_plain",
    "validate_hyperparams",
]


def _conf_dir(checkout: Path | None = None, prefixes: Sequence[str] | None = None) -> Path:
    """The bundled YAML files: the checkout's ``zoo_configs/`` (also an editable install's), else the
    copy a wheel installs under ``<prefix>/share/usvhunt_sb3/zoo_configs`` (setup.cfg ``data_files``).

    :param checkout: the checkout's folder (default: next to the package).
    :param prefixes: install prefixes to look in (default: this interpreter's, and the user's).
    """
    checkout = checkout or Path(__file__).resolve().parent.parent / "zoo_configs"
    if checkout.is_dir():
        return checkout
    if prefixes is None:
        import site
        import sys
        import sysconfig

        prefixes = (sysconfig.get_path("data"), sys.prefix, sys.base_prefix, site.getuserbase())
    for prefix in prefixes:
        installed = Path(prefix) / "share" / "usvhunt_sb3" / "zoo_configs"
        if installed.is_dir():
            return installed
    return checkout  # missing: the error that reads it names the checkout's path


#: Folder of the bundled YAML files (the repository's ``zoo_configs/``; installed: see ``_conf_dir``).
CONF_DIR = _conf_dir()

#: Module prefixes from which dotted names may be imported (matched on whole components).
ALLOWED_MODULE_PREFIXES: tuple[str, ...] = (
    "torch.nn",
    "torch.optim",
    "usvhunt_sb3",
    "stable_baselines3",
    "sb3_contrib",
)

#: Shorthands expanded before the allow-list check (rl-zoo3 configs write ``nn.ReLU``).
_NAME_SHORTHANDS = {"nn": "torch.nn", "th.nn": "torch.nn"}

#: Keys of a section, in documentation order.
HYPERPARAM_KEYS: tuple[str, ...] = (
    "n_timesteps",
    "policy",
    "n_envs",
    "policy_kwargs",
    "n_steps",
    "batch_size",
    "n_epochs",
    "learning_rate",
    "gamma",
    "gae_lambda",
    "clip_range",
    "clip_range_vf",
    "normalize_advantage",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "target_kl",
    "bc_coef",
    "bc_metric",
    "bc_min_friends",
    "bc_sparse_coef",
    "ppo_skip_failed",
    "ppo_dropout",
    "teacher_kwargs",
    "teacher_model",
    "teacher_guard",
    "teacher_handover",
    "action_guard",
    "action_handover",
    "env_kwargs",
    "curriculum",
    "pretrain",
)
_MAPPING_KEYS = ("policy_kwargs", "teacher_kwargs", "action_guard", "env_kwargs", "curriculum", "pretrain")
#: Mapping keys that may be null (the feature is off).
_OPTIONAL_MAPPINGS = ("action_guard", "curriculum", "pretrain")
#: Keys that drive the run itself (the worlds, the warm start, the teacher) ...
_RUN_KEYS = (
    "n_timesteps",
    "n_envs",
    "env_kwargs",
    "curriculum",
    "pretrain",
    "teacher_kwargs",
    "teacher_model",
    "teacher_guard",
    "teacher_handover",
    "action_guard",
    "action_handover",
)
#: ... and the keys passed to the algorithm's constructor.
_ALGO_KEYS = tuple(k for k in HYPERPARAM_KEYS if k not in _RUN_KEYS)

_DOTTED = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)+$")
_NAME_KEY = re.compile(r"(_class|_fn)$")


# ---------------------------------------------------------------------------------- file access
def default_conf_path(algo: str) -> Path:
    """The bundled YAML file of ``algo``: ``zoo_configs/<algo>.yml``, else ``zoo_configs/dpomh.yml``.

    Algorithms built on DPOMH-PPO (``il`` and the encoder baselines) share ``dpomh.yml`` unless a
    file of their own exists.

    :param algo: algorithm name.
    """
    own = CONF_DIR / f"{algo}.yml"
    return own if own.is_file() else CONF_DIR / "dpomh.yml"


def resolve_conf_path(conf: str | Path) -> Path:
    """A ``--conf`` value: the file itself, else a bundled one by name (``dpomh_tuned`` or
    ``dpomh_tuned.yml`` in :data:`CONF_DIR`), so that an installed package finds its recipes too.

    :param conf: a path, or the name of a bundled YAML file.
    :return: the path to read (``conf`` itself when neither exists: the reader names it).
    """
    path = Path(conf)
    if path.is_file() or path.parent not in (Path("."), Path("zoo_configs")):
        return path
    for bundled in (CONF_DIR / path.name, CONF_DIR / (path.name + ".yml")):
        if bundled.is_file():
            return bundled
    return path


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping (safe_load keeps the last
    and drops the first without a word: a section written twice would lose its first copy).

    The check runs in ``flatten_mapping``, once per mapping node and before SafeLoader merges
    ``<<: *anchor`` keys into it (it rewrites a merged anchor's node in place, so a later check
    would see an override of a merged key as a repeat). Two ``<<`` keys are a repeat;
    ``<<: [*a, *b]`` merges both.
    """

    def flatten_mapping(self, node: yaml.MappingNode) -> None:
        checked: set[int] = self.__dict__.setdefault("_checked_nodes", set())
        if id(node) not in checked:
            checked.add(id(node))
            seen: set[Any] = set()
            for key_node, _ in node.value:
                merge = key_node.tag == "tag:yaml.org,2002:merge"
                key: Any = "<<" if merge else self.construct_object(key_node)
                try:
                    hash(key)
                except TypeError:
                    continue  # SafeLoader's own error names an unhashable key
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key {key!r} appears twice in one mapping", key_node.start_mark
                    )
                seen.add(key)
        super().flatten_mapping(node)


# PyYAML (YAML 1.1) reads 1e6, 1.5e3 and .5e3 as strings: its floats need a dot and a signed
# exponent. YAML 1.2 and every reader of a command line take them as numbers, so the loader does
# too: an exponent with or without a sign, after digits with or without a dot (the forms without an
# exponent are PyYAML's own floats already).
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"hyperparameter file {str(path)!r} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path.name} is not a text (UTF-8) YAML file") from None
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # a SafeLoader subclass
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err)
        raise ValueError(f"malformed YAML in {path.name}{where}: {problem}") from err
    if data is None or data == {}:
        raise ValueError(
            f"hyperparameter file {path.name} is empty: expected a 'default:' section and/or "
            "'usv_hunt-NvM:' sections (see zoo_configs/dpomh.yml)"
        )
    if not isinstance(data, dict):
        raise ValueError(f"{path.name}: the top level must map env ids to sections, got {type(data).__name__}")
    return data


def canonical_env_id(env_id: str) -> str:
    """``"12v6"`` or ``"usv_hunt-12v6"`` -> ``"usv_hunt-12v6"``.

    :param env_id: an env id or scenario name.
    :raises ValueError: if it is not of the form ``usv_hunt-NvM``.
    """
    n, m = parse_scenario(env_id)
    return f"usv_hunt-{n}v{m}"


def load_hyperparams(
    path: str | Path | None,
    env_id: str,
    algo: str = "dpomh",
    overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Read the hyperparameters of ``env_id``: ``default:`` merged with the env id's section.

    :param path: YAML file; None uses :func:`default_conf_path` of ``algo``.
    :param env_id: ``usv_hunt-NvM`` (or ``NvM``); any N, M without a section falls back to ``default``.
    :param algo: algorithm name (selects the default file and names it in messages).
    :param overrides: values applied last (as from ``--hyperparams``), merged like a section.
    :return: the validated, plain (YAML-serialisable) hyperparameters; see :func:`algo_kwargs` for
        the resolved constructor arguments.
    :raises FileNotFoundError: if the file does not exist.
    :raises ValueError: on malformed YAML (file name and line), an unknown key (listing the valid
        ones) or a bad value (field name and allowed range).
    """
    path = default_conf_path(algo) if path is None else Path(path)
    data = _read_yaml(path)
    env_id = canonical_env_id(env_id)
    sections: dict[str, Mapping[str, Any]] = {}
    for key, section in data.items():
        name = "default" if key == "default" else None
        if name is None:
            try:
                name = canonical_env_id(str(key))
            except ValueError:
                raise ValueError(
                    f"{path.name}: top-level key {key!r} is neither 'default' nor an env id 'usv_hunt-NvM'"
                ) from None
        if name in sections:
            raise ValueError(f"{path.name}: env id {name!r} appears twice")
        if section is None:
            section = {}
        if not isinstance(section, Mapping):
            raise ValueError(f"{path.name}: section {key!r} must be a mapping, got {type(section).__name__}")
        _check_known(section, f"{path.name} [{key}]")
        sections[name] = section
    if "default" not in sections and env_id not in sections:  # nothing of the file would apply
        raise ValueError(
            f"{path.name} has no 'default' section and none for {env_id!r}, so none of it applies to "
            f"this env; its sections: {sorted(sections)}"
        )
    merged = merge_hyperparams(sections.get("default", {}), sections.get(env_id, {}))
    if overrides:
        _check_known(overrides, "overrides")
        merged = merge_hyperparams(merged, overrides)
    try:
        return validate_hyperparams(merged, env_id)
    except ValueError as err:
        raise ValueError(f"{path.name} [{env_id}] ({algo}): {err}") from None


def merge_hyperparams(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``update`` over ``base``; mapping-valued keys are merged one level deep.

    :param base: lower-priority hyperparameters.
    :param update: higher-priority hyperparameters.
    :return: a new dict (inputs are not modified).
    """
    out = copy.deepcopy(dict(base))
    for key, value in update.items():
        if key in _MAPPING_KEYS and isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            merged = {**out[key], **copy.deepcopy(dict(value))}
            if key == "policy_kwargs":
                _drop_foreign_extractor_kwargs(merged, out[key], value)
            out[key] = merged
        else:
            out[key] = copy.deepcopy(value)
    return out


def _drop_foreign_extractor_kwargs(merged: dict[str, Any], old: Mapping[str, Any], new: Mapping[str, Any]) -> None:
    """Extractor kwargs belong to their class: a new class without new kwargs starts from none; new
    kwargs for the same class are merged over the old ones (``dropout=0.1`` keeps ``embed_dim``)."""
    cls_key, kw_key = "features_extractor_class", "features_extractor_kwargs"
    same_class = cls_key not in new or _same_object(new[cls_key], old.get(cls_key))
    if not same_class and kw_key not in new and kw_key in old:
        del merged[kw_key]
    elif same_class and isinstance(new.get(kw_key), Mapping) and isinstance(old.get(kw_key), Mapping):
        merged[kw_key] = {**copy.deepcopy(dict(old[kw_key])), **copy.deepcopy(dict(new[kw_key]))}


def _same_object(a: Any, b: Any) -> bool:
    """Whether two classes or dotted names denote the same object (names may differ in module path)."""

    def obj(x: Any) -> Any:
        if isinstance(x, str):
            try:
                return resolve_name(x)
            except ValueError:
                return x
        return x

    return obj(a) is obj(b)


def to_plain(value: Any) -> Any:
    """A YAML-safe copy: classes and functions become dotted names, tuples lists, paths strings.

    :param value: hyperparameters, possibly holding resolved objects.
    :return: plain Python data (dict, list, str, int, float, bool, None).
    """
    if isinstance(value, Mapping):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, type) or inspect.isfunction(value):
        return f"{value.__module__}.{value.__qualname__}"
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return value.item()
    return value


def _check_known(section: Mapping[str, Any], where: str) -> None:
    unknown = sorted(set(section) - set(HYPERPARAM_KEYS))
    if unknown:
        raise ValueError(f"{where}: unknown hyperparameter(s) {unknown}; valid keys: {list(HYPERPARAM_KEYS)}")


# ---------------------------------------------------------------------------------- validation
def validate_hyperparams(hp: Mapping[str, Any], env_id: str | None = None) -> dict[str, Any]:
    """Check and normalise merged hyperparameters.

    Numbers given as strings (PyYAML reads ``1e6`` as a string) or as integral floats are converted.

    :param hp: merged hyperparameters.
    :param env_id: ``usv_hunt-NvM``; when given, ``env_kwargs`` is checked against the scenario's
        :class:`HuntConfig` and ``batch_size`` against the rollout size.
    :return: a normalised copy.
    :raises ValueError: on an unknown key or a bad value, naming the field and its allowed range.
    """
    _check_known(hp, "hyperparameters")
    out: dict[str, Any] = copy.deepcopy(dict(hp))
    for key in ("n_timesteps", "n_envs", "n_steps", "n_epochs"):
        if key in out:
            out[key] = _as_int(key, out[key], low=1)
    if "batch_size" in out:
        out["batch_size"] = _as_int("batch_size", out["batch_size"], low=2)
    if "gamma" in out:
        out["gamma"] = _as_float("gamma", out["gamma"], 0.0, 1.0, low_open=True)
    if "gae_lambda" in out:
        out["gae_lambda"] = _as_float("gae_lambda", out["gae_lambda"], 0.0, 1.0)
    for key in ("ent_coef", "vf_coef"):
        if key in out:
            out[key] = _as_float(key, out[key], 0.0)
    if "bc_coef" in out:
        if isinstance(out["bc_coef"], str) and out["bc_coef"].startswith("lin_"):
            parse_schedule("bc_coef", out["bc_coef"])  # a linear fade of the teacher term to 0
        else:
            try:
                out["bc_coef"] = _as_float("bc_coef", out["bc_coef"], 0.0)
            except ValueError:
                raise ValueError(
                    f"bc_coef={out['bc_coef']!r} is invalid: allowed a number >= 0 or 'lin_<number > 0>'"
                ) from None
    if "bc_metric" in out:
        from .algos.dpomh.dpomh import check_bc_metric

        check_bc_metric(out["bc_metric"])
    if "bc_min_friends" in out:
        from .algos.dpomh.dpomh import check_bc_min_friends

        out["bc_min_friends"] = check_bc_min_friends(out["bc_min_friends"])
    if "bc_sparse_coef" in out:
        from .algos.dpomh.dpomh import check_bc_sparse_coef

        out["bc_sparse_coef"] = check_bc_sparse_coef(out["bc_sparse_coef"], out.get("bc_min_friends", 0))
    if "max_grad_norm" in out:
        out["max_grad_norm"] = _as_float("max_grad_norm", out["max_grad_norm"], 0.0, low_open=True)
    if out.get("target_kl") is not None:
        out["target_kl"] = _as_float("target_kl", out["target_kl"], 0.0, low_open=True)
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if out.get(key) is None:
            continue
        schedule = parse_schedule(key, out[key])
        if not (isinstance(out[key], str) and out[key].startswith("lin_")):
            # '3e-4' (as YAML 1.1 read it, in older run records) and 3e-4 are one value
            out[key] = schedule
    for key in ("normalize_advantage", "ppo_skip_failed", "ppo_dropout"):
        if key in out and not isinstance(out[key], bool):
            raise ValueError(f"{key} must be true or false, got {out[key]!r}")
    if "policy" in out:
        _check_policy(out["policy"])
    for key in _MAPPING_KEYS:
        value = out.get(key)
        if value is None and key not in _OPTIONAL_MAPPINGS:
            out[key] = {}
        elif value is not None and not isinstance(value, Mapping):
            hint = " (rl-zoo3's eval'd 'dict(...)' strings are not supported: write a YAML mapping)"
            raise ValueError(f"{key} must be a mapping{hint if isinstance(value, str) else ''}, got {value!r}")
        elif value is not None:
            out[key] = dict(value)
    if "policy_kwargs" in out:
        _check_policy_kwargs(out.get("policy", "DPOMHPolicy"), out["policy_kwargs"])
    if out.get("teacher_kwargs"):
        out["teacher_kwargs"] = _check_teacher_kwargs(out["teacher_kwargs"])
    if out.get("teacher_model") is not None:
        model = out["teacher_model"]
        if not isinstance(model, str) or not (model == "pretrained" or Path(model).is_file()):
            raise ValueError(f"teacher_model={model!r} is invalid: allowed null, 'pretrained' or a saved model's path")
    if out.get("teacher_guard") is not None:
        out["teacher_guard"] = _as_float("teacher_guard", out["teacher_guard"], 0.0, low_open=True)
    if out.get("teacher_handover") is not None:
        from .policies.handover import check_min_friends

        out["teacher_handover"] = check_min_friends(out["teacher_handover"], "teacher_handover")
        if out.get("teacher_model") is None:  # the heuristic would hand over to itself: nothing would change
            raise ValueError("teacher_handover needs teacher_model (a saved model that hands over to the heuristic)")
    if out.get("action_handover") is not None:
        from .policies.guard import check_min_friends

        out["action_handover"] = check_min_friends(out["action_handover"], "action_handover")
    if out.get("action_guard") is not None:
        from .policies.guard import check_action_guard

        out["action_guard"] = check_action_guard(out["action_guard"])
    if out.get("curriculum") is not None:
        _check_curriculum(out["curriculum"])
    if out.get("pretrain") is not None:
        from .imitation import validate_pretrain

        out["pretrain"] = validate_pretrain(out["pretrain"])
        if out["pretrain"]["teacher"] == "bc_teacher" and out.get("teacher_model") is None:
            raise ValueError("pretrain.teacher='bc_teacher' needs teacher_model (a saved model or 'pretrained')")
    if env_id is not None:
        env_id = canonical_env_id(env_id)
        n_usvs, _ = parse_scenario(env_id)
        env_kwargs = out.get("env_kwargs", {})
        owner = f"the env id (here {env_id!r})"
        refuse_owned_overrides(env_kwargs, {"n_usvs": owner, "n_evaders": owner})
        try:
            HuntConfig.from_scenario(env_id, **env_kwargs)
        except ValueError as err:
            raise ValueError(f"env_kwargs: {err}") from None
        if {"batch_size", "n_steps", "n_envs"} <= set(out):
            rollout = out["n_steps"] * out["n_envs"] * n_usvs
            batch = out["batch_size"]
            if rollout % batch:
                divisors = [d for d in range(2, rollout + 1) if rollout % d == 0]
                near = sorted(divisors, key=lambda d: abs(d - batch))[:3]
                raise ValueError(
                    f"batch_size={batch} must divide the rollout size n_steps * n_envs * n_usvs = "
                    f"{out['n_steps']} * {out['n_envs']} * {n_usvs} = {rollout} (so that every minibatch "
                    f"is full); allowed: a divisor of {rollout}, e.g. {sorted(near)} "
                    f"(--hyperparams batch_size={sorted(near)[0]})"
                )
    return out


def _as_int(name: str, value: Any, low: int) -> int:
    number = _number(name, value, f"an integer >= {low}")
    if not float(number).is_integer():
        raise ValueError(f"{name}={value!r} is out of range: must be an integer >= {low}")
    number = int(number)
    if number < low:
        raise ValueError(f"{name}={value!r} is out of range: must be an integer >= {low}")
    return number


def _as_float(name: str, value: Any, low: float = -math.inf, high: float = math.inf, low_open: bool = False) -> float:
    left = "(" if low_open else "["
    right = "]" if math.isfinite(high) else ")"  # inf itself is refused
    allowed = f"{left}{low:g}, {high:g}{right}"
    number = float(_number(name, value, f"a number in {allowed}"))
    if not (math.isfinite(number) and (number > low if low_open else number >= low) and number <= high):
        raise ValueError(f"{name}={value!r} is out of range: allowed {allowed}")
    return number


def _number(name: str, value: Any, expected: str) -> float | int:
    if isinstance(value, bool):
        raise ValueError(f"{name} must be {expected}, got {value!r}")
    if isinstance(value, int | float):
        return value
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    raise ValueError(f"{name} must be {expected}, got {value!r}")


def uses_teacher(hp: Mapping[str, Any]) -> bool:
    """Whether validated hyperparameters ask for a behaviour-cloning term (``bc_coef`` > 0 or a
    schedule, or ``bc_sparse_coef`` > 0).

    :param hp: validated hyperparameters.
    """
    bc = hp.get("bc_coef", 0.0)
    return isinstance(bc, str) or callable(bc) or float(bc) > 0 or float(hp.get("bc_sparse_coef", 0.0)) > 0


def parse_schedule(name: str, value: Any) -> float | Callable[[float], float]:
    """A constant or rl-zoo3 linear schedule: ``3e-4`` or ``"lin_3e-4"`` (decays to 0 at the end).

    :param name: field name (for messages).
    :param value: a number > 0, or ``"lin_<number > 0>"``.
    :return: the float, or a picklable schedule of the remaining progress (1 -> 0).
    :raises ValueError: if the value is not > 0 or not of either form.
    """
    if isinstance(value, str) and value.startswith("lin_"):
        start = _as_float(name, value[4:], 0.0, low_open=True)
        from stable_baselines3.common.utils import LinearSchedule

        return LinearSchedule(start, 0.0, 1.0)
    try:
        return _as_float(name, value, 0.0, low_open=True)
    except ValueError:
        raise ValueError(f"{name}={value!r} is invalid: allowed a number > 0 or 'lin_<number > 0>'") from None


# ---------------------------------------------------------------------------------- dotted names
def resolve_name(name: str) -> Any:
    """Import the object named by a dotted path, from allow-listed modules only.

    :param name: e.g. ``"torch.nn.ReLU"`` or ``"usvhunt_sb3.extractors.FEBExtractor"``; ``nn.X`` is
        short for ``torch.nn.X``.
    :return: the object.
    :raises ValueError: if the name is malformed, private, outside :data:`ALLOWED_MODULE_PREFIXES`
        or does not exist.
    """
    if not isinstance(name, str) or not _DOTTED.match(name):
        raise ValueError(f"{name!r} is not a dotted name like 'torch.nn.ReLU'")
    for short, full in _NAME_SHORTHANDS.items():
        if name.startswith(short + "."):
            name = full + name[len(short) :]
            break
    if not any(name == p or name.startswith(p + ".") for p in ALLOWED_MODULE_PREFIXES):
        raise ValueError(f"{name!r} is not importable from the allowed modules {list(ALLOWED_MODULE_PREFIXES)}")
    parts = name.split(".")
    if any(p.startswith("_") for p in parts):
        raise ValueError(f"{name!r} names a private attribute; only public names may be imported")
    # Longest importable module, then attributes; never import a module outside the allow-list.
    for cut in range(len(parts), 0, -1):
        module_name = ".".join(parts[:cut])
        if not any(module_name == p or module_name.startswith(p + ".") for p in ALLOWED_MODULE_PREFIXES):
            break
        try:
            obj: Any = importlib.import_module(module_name)
        except ImportError:
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            raise ValueError(f"{name!r} does not exist (module {module_name!r} has no {attr!r})") from None
        return obj
    raise ValueError(f"{name!r} does not exist (no importable module)")


def _resolve_names(value: Any, key: str | None = None) -> Any:
    """Resolve string values of ``*_class`` / ``*_fn`` keys, recursively."""
    if isinstance(value, Mapping):
        return {k: _resolve_names(v, str(k)) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_resolve_names(v, key) for v in value)
    if key is not None and _NAME_KEY.search(key) and isinstance(value, str):
        obj = resolve_name(value)
        if key.endswith("_class") and not isinstance(obj, type):
            raise ValueError(f"{key}={value!r} must name a class, got {type(obj).__name__}")
        return obj
    return value


def resolve_policy_kwargs(policy_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` with dotted names (values of ``*_class`` / ``*_fn`` keys) imported.

    :param policy_kwargs: plain mapping from YAML.
    :return: a new dict ready for the policy.
    :raises ValueError: from :func:`resolve_name`.
    """
    try:
        return _resolve_names(dict(policy_kwargs))
    except ValueError as err:
        raise ValueError(f"policy_kwargs: {err}") from None


def _policy_class(policy: Any) -> type:
    from .algos import DPOMHPPO

    if isinstance(policy, type):
        return policy
    if not isinstance(policy, str):
        raise ValueError(f"policy must be a policy alias or a dotted class name, got {policy!r}")
    if policy in DPOMHPPO.policy_aliases:
        return DPOMHPPO.policy_aliases[policy]
    if "." in policy:
        obj = resolve_name(policy)
        if isinstance(obj, type):
            return obj
    raise ValueError(
        f"policy={policy!r} is unknown: allowed aliases {sorted(DPOMHPPO.policy_aliases)} "
        "or an allow-listed dotted class name"
    )


def _check_policy(policy: Any) -> None:
    _policy_class(policy)


def _check_policy_kwargs(policy: Any, policy_kwargs: Mapping[str, Any]) -> None:
    resolve_policy_kwargs(policy_kwargs)
    params = inspect.signature(_policy_class(policy).__init__).parameters
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return
    valid = sorted(set(params) - {"self", "observation_space", "action_space", "lr_schedule"})
    unknown = sorted(set(policy_kwargs) - set(valid))
    if unknown:
        raise ValueError(f"policy_kwargs: unknown key(s) {unknown} for policy {policy!r}; valid keys: {valid}")


def _check_curriculum(curriculum: Mapping[str, Any]) -> None:
    try:
        from .callbacks import CurriculumCallback
    except ImportError:  # the callbacks module is optional for loading a file
        return
    params = inspect.signature(CurriculumCallback.__init__).parameters
    if not any(p.kind is p.VAR_KEYWORD for p in params.values()):
        valid = sorted(set(params) - {"self", "verbose"})
        unknown = sorted(set(curriculum) - set(valid))
        if unknown:
            raise ValueError(f"curriculum: unknown key(s) {unknown}; valid keys: {valid}")
    try:
        CurriculumCallback(**curriculum)
    except (TypeError, ValueError) as err:
        raise ValueError(f"curriculum: {err}") from None


def _check_teacher_kwargs(kwargs: Mapping[str, Any]) -> dict[str, float]:
    from .policies.scripted import HeuristicPolicy

    numbers = {k: _number(f"teacher_kwargs.{k}", v, "a number") for k, v in kwargs.items()}
    try:
        return HeuristicPolicy.check_params(numbers)
    except ValueError as err:
        raise ValueError(f"teacher_kwargs: {err}") from None


# ---------------------------------------------------------------------------------- use
def algo_kwargs(hp: Mapping[str, Any]) -> dict[str, Any]:
    """Constructor keyword arguments of the algorithm from validated hyperparameters.

    Drops the run-level keys (``n_timesteps``, ``n_envs``, ``teacher_kwargs``, ``env_kwargs``, ``curriculum``,
    ``pretrain``), turns
    ``lin_`` strings into schedules and imports the dotted names of ``policy_kwargs``.

    :param hp: output of :func:`load_hyperparams` (possibly with further overrides).
    :return: keyword arguments for e.g. :class:`~usvhunt_sb3.algos.DPOMHPPO`.
    """
    out = {k: copy.deepcopy(v) for k, v in hp.items() if k in _ALGO_KEYS}
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if out.get(key) is not None:
            out[key] = parse_schedule(key, out[key])
    if isinstance(out.get("bc_coef"), str):
        out["bc_coef"] = parse_schedule("bc_coef", out["bc_coef"])
    if isinstance(out.get("policy"), str) and "." in out["policy"]:
        out["policy"] = _policy_class(out["policy"])
    if "policy_kwargs" in out:
        out["policy_kwargs"] = resolve_policy_kwargs(out["policy_kwargs"])
    return out


def parse_overrides(items: Sequence[str] | None) -> dict[str, Any]:
    """Parse ``key=value`` strings (``--hyperparams``/``--env-kwargs``); values are read as YAML.

    Dotted keys nest: ``policy_kwargs.lstm_hidden_size=64`` gives
    ``{"policy_kwargs": {"lstm_hidden_size": 64}}``.

    :param items: strings such as ``n_steps=64``, ``learning_rate=lin_1e-3``, ``pre_rnn_arch=[64,64]``.
    :return: the nested mapping.
    :raises ValueError: on an item without ``=`` or a value that is not valid YAML.
    """
    out: dict[str, Any] = {}
    for item in items or ():
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"override {item!r} must have the form key=value")
        try:
            value = yaml.load(raw, Loader=_UniqueKeyLoader) if raw.strip() else None  # 1e6 is a number
        except yaml.YAMLError as err:
            raise ValueError(f"override {item!r}: the value is not valid YAML ({err})") from None
        target = out
        *parents, leaf = key.split(".")
        for parent in parents:
            node = target.setdefault(parent, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {item!r} conflicts with an earlier value of {parent!r}")
            target = node
        target[leaf] = value
    return out
