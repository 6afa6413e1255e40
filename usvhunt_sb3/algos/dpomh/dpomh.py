"""DPOMH-PPO (Xia et al., 2023): recurrent PPO with a centralised critic and set-embedding encoders.

:class:`DPOMHPPO` is sb3-contrib's :class:`~sb3_contrib.RecurrentPPO` (same rollout buffer, same
loss) with :class:`~usvhunt_sb3.algos.dpomh.policies.DPOMHPolicy` as default policy, and a
:meth:`DPOMHPPO.load` that can move a model to a fleet of another size (set capacities ``K``).
"""

from __future__ import annotations

import contextlib
import io
import json
import pathlib
import zipfile
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.buffers import RecurrentDictRolloutBuffer
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import explained_variance

from usvhunt_sb3.algos.dpomh.policies import DPOMHPolicy
from usvhunt_sb3.algos.dpomh.teacher import TEACHER_ACTIVE_KEY, TEACHER_KEY, TeacherRolloutBuffer
from usvhunt_sb3.contract import split_keys

__all__ = ["DPOMHPPO", "check_bc_min_friends", "check_bc_sparse_coef", "check_capacity_compatible"]

SelfDPOMHPPO = TypeVar("SelfDPOMHPPO", bound="DPOMHPPO")


def check_capacity_compatible(saved_space: spaces.Space, new_space: spaces.Space) -> bool:
    """Check that two contract Dict spaces differ at most in their set capacities ``K``.

    Keys must be identical, a set must stay a set with the same per-row feature size ``F`` and dtype,
    and flat keys must keep their shape and dtype. Bounds are not compared.

    :param saved_space: the observation space the model was trained with.
    :param new_space: the observation space to run it on.
    :return: True if some capacity ``K`` differs, False if all shapes are identical.
    :raises TypeError: if either space is not a Dict space.
    :raises ValueError: naming the key and the shapes, if the spaces differ beyond capacities.
    """
    for name, space in (("saved", saved_space), ("new", new_space)):
        if not isinstance(space, spaces.Dict):
            raise TypeError(f"the {name} observation space must be a gymnasium.spaces.Dict, got {type(space).__name__}")
    saved_keys, new_keys = set(saved_space.spaces), set(new_space.spaces)
    if saved_keys != new_keys:
        raise ValueError(
            "observation keys differ from the saved model's: "
            f"missing {sorted(saved_keys - new_keys)}, unexpected {sorted(new_keys - saved_keys)}"
        )
    saved_sets, saved_flat = split_keys(saved_space)
    new_sets, _ = split_keys(new_space)
    if set(saved_sets) != set(new_sets):
        changed = sorted(set(saved_sets) ^ set(new_sets))
        raise ValueError(f"keys {changed} are sets (with a _mask key) in one space and flat keys in the other")
    capacity_changed = False
    for key in saved_sets:
        old, new = saved_space.spaces[key], new_space.spaces[key]
        if old.shape[1] != new.shape[1] or old.dtype != new.dtype:
            raise ValueError(
                f"set {key!r}: saved shape (K, F) = {old.shape} {old.dtype}, new {new.shape} {new.dtype}; "
                "only the capacity K may change, not the feature size F or the dtype"
            )
        capacity_changed |= old.shape[0] != new.shape[0]
    for key in saved_flat:
        old, new = saved_space.spaces[key], new_space.spaces[key]
        if old.shape != new.shape or old.dtype != new.dtype:
            raise ValueError(
                f"flat key {key!r}: saved shape {old.shape} {old.dtype}, new {new.shape} {new.dtype}; "
                "flat keys must keep their shape"
            )
    return capacity_changed


#: Error measures of the behaviour-cloning term (``bc_metric``); see :func:`bc_error`.
BC_METRICS = ("mse", "heading_speed")


def check_bc_metric(metric: Any) -> str:
    """Return ``metric`` if it is one of :data:`BC_METRICS`.

    :param metric: the ``bc_metric`` setting.
    :return: the same name.
    :raises ValueError: naming the setting and the allowed values.
    """
    if metric not in BC_METRICS:
        raise ValueError(f"bc_metric={metric!r} is invalid: allowed {list(BC_METRICS)}")
    return metric


#: Mean-action norm below which ``bc_error(..., "heading_speed")`` stops dividing by ``|m|`` (5 % of full speed).
HEADING_EPS = 0.05


def bc_error(mean: th.Tensor, target: th.Tensor, metric: str = "mse") -> th.Tensor:
    """Per-sample error of mean actions against teacher actions, both ``(..., 2)``.

    ``"mse"``: ``|m - t|^2``, which is ``(|m| - |t|)^2 + 2 |m| |t| (1 - cos)``: where the heading is
    uncertain a shorter ``m`` lowers it, so the fitted mean shrinks, and the world (speed
    ``v_max * min(1, |a|)``) slows the USV down. ``"heading_speed"``: ``(|m| - s)^2 + 2 s^2 (1 - cos)``
    with ``s = min(1, |t|)`` the teacher's commanded speed: the same as ``"mse"`` where ``|m| = |t| <= 1``,
    but the heading term no longer pays the student to shrink (its best norm is the teacher's speed,
    whatever the heading's spread). Its cosine divides by ``max(|m|, HEADING_EPS)``: below
    :data:`HEADING_EPS` the heading term is linear in ``m`` (``2 s^2 (1 - m.t_hat / eps)``), so its
    gradient stays bounded (``2 s^2 / eps``) where the cosine's would grow as ``1 / |m|`` (at a
    fresh network's means of about 0.003, a few rows would carry most of the gradient).

    :param mean: the policy's mean actions.
    :param target: the teacher's actions.
    :param metric: one of :data:`BC_METRICS`.
    :return: the errors, shape ``mean.shape[:-1]``.
    :raises ValueError: on an unknown metric.
    """
    if check_bc_metric(metric) == "mse":
        return ((mean - target) ** 2).sum(dim=-1)
    norm = th.linalg.vector_norm(mean, dim=-1)
    target_norm = th.linalg.vector_norm(target, dim=-1)
    speed = target_norm.clamp(max=1.0)
    # Near a zero mean the heading is undefined: a linear pull along the teacher's heading instead.
    cos = (mean * target).sum(dim=-1) / (norm.clamp(min=HEADING_EPS) * target_norm).clamp(min=1e-6)
    return (norm - speed) ** 2 + 2.0 * speed**2 * (1.0 - cos)


#: The observation key whose valid rows count the friends a USV sees (``bc_min_friends``).
FRIENDS_MASK_KEY = "friends_mask"


def check_bc_min_friends(value: Any, name: str = "bc_min_friends") -> int:
    """Validate ``bc_min_friends``: an integer >= 0 (0: the teacher term weighs every row).

    :param value: the setting.
    :param name: the name in the error message.
    :return: the value as an int.
    :raises ValueError: if it is not an integer >= 0.
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name}={value!r} is out of range: allowed an integer >= 0 (0: every row)")
    return int(value)


def check_bc_sparse_coef(value: Any, bc_min_friends: int) -> float:
    """Validate ``bc_sparse_coef``: a finite number >= 0, and above 0 only with ``bc_min_friends`` > 0.

    :param value: the setting.
    :param bc_min_friends: the threshold it goes with (already validated).
    :return: the value as a float.
    :raises ValueError: if it is out of range, or set without a threshold.
    """
    value = _check_bc_coef(value, "bc_sparse_coef")
    if value > 0 and bc_min_friends == 0:
        raise ValueError(
            f"bc_sparse_coef={value!r} needs bc_min_friends > 0 (the rows below that threshold are the ones it "
            "weighs); with bc_min_friends=0 the teacher term already weighs every row by bc_coef"
        )
    return value


@contextlib.contextmanager
def _dropout_off(module: th.nn.Module) -> Any:
    """Run every dropout layer of ``module`` as an identity (p = 0) inside the block."""
    layers = [m for m in module.modules() if isinstance(m, th.nn.modules.dropout._DropoutNd)]
    saved = [m.p for m in layers]
    for m in layers:
        m.p = 0.0
    try:
        yield
    finally:
        for m, p in zip(layers, saved, strict=True):
            m.p = p


def saved_data_json(path: str | pathlib.Path | io.BufferedIOBase) -> dict[str, Any]:
    """A saved model's ``data`` entry as its raw JSON (attribute names, plain values such as
    ``num_timesteps``), without loading the parameters; empty if the file cannot be read so.

    :param path: the ``.zip`` (or an open file, left at its position).
    :return: the parsed JSON object.
    """
    from stable_baselines3.common.save_util import open_path

    try:
        if isinstance(path, io.BufferedIOBase):  # read it, and leave it open where it was
            start = path.tell()
            try:
                with zipfile.ZipFile(path) as archive:
                    data = json.loads(archive.read("data"))
            finally:
                path.seek(start)
        else:
            with open_path(path, "r", verbose=0, suffix="zip") as file, zipfile.ZipFile(file) as archive:
                data = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return {}
    return data if isinstance(data, dict) else {}


def _rows_mean(values: th.Tensor, rows: th.Tensor) -> th.Tensor:
    """The mean over the selected rows (as ``th.mean(values[rows])``); 0 where none is selected (a
    minibatch of failed USVs only: no policy signal)."""
    return th.mean(values[rows]) if bool(rows.any()) else values.sum() * 0.0


def _check_bc_coef(value: Any, name: str) -> float:
    if isinstance(value, bool) or not (isinstance(value, int | float) and np.isfinite(value) and value >= 0):
        raise ValueError(f"{name}={value!r} is out of range: must be a finite number >= 0")
    return float(value)


class DPOMHPPO(RecurrentPPO):
    """DPOMH-PPO: :class:`~sb3_contrib.RecurrentPPO` with the DPOMH recurrent actor-critic by default.

    All arguments are RecurrentPPO's; the policy defaults to ``"DPOMHPolicy"`` (the stock
    ``"MlpLstmPolicy"`` / ``"CnnLstmPolicy"`` / ``"MultiInputLstmPolicy"`` aliases still work).
    ``policy_kwargs`` may set e.g. ``rnn_type``, ``centralised_critic``, ``pre_rnn_arch``,
    ``lstm_hidden_size`` and ``features_extractor_kwargs`` (see
    :class:`~usvhunt_sb3.algos.dpomh.policies.DPOMHPolicy`).

    :param policy: policy class or alias.
    :param env: environment (its observation space must be a contract Dict for ``DPOMHPolicy``).
    :param learning_rate: learning rate or schedule.
    :param n_steps: steps per environment per rollout.
    :param batch_size: minibatch size (in transitions).
    :param n_epochs: optimisation epochs per rollout.
    :param gamma: discount factor.
    :param gae_lambda: GAE lambda.
    :param clip_range: PPO clip range or schedule.
    :param clip_range_vf: value clip range or schedule (None: no clipping).
    :param normalize_advantage: normalise advantages per minibatch.
    :param ent_coef: entropy coefficient.
    :param vf_coef: value loss coefficient.
    :param max_grad_norm: gradient clipping norm.
    :param use_sde: use gSDE.
    :param sde_sample_freq: gSDE noise resampling frequency.
    :param target_kl: KL early-stopping threshold.
    :param stats_window_size: episodes averaged in the rollout logs.
    :param tensorboard_log: tensorboard log directory (None: no tensorboard).
    :param policy_kwargs: keyword arguments for the policy.
    :param verbose: verbosity level.
    :param seed: random seed.
    :param device: torch device.
    :param bc_coef: weight of a behaviour-cloning term ``||mean action - teacher action||^2`` added
        to PPO's loss on the rollout's own transitions (0: plain RecurrentPPO), or a schedule of the
        remaining progress (1 -> 0) like ``learning_rate``'s, to fade the teacher out. Needs a
        teacher, given with :meth:`set_teacher`; the training CLI uses the heuristic when the zoo
        config sets it.
    :param bc_metric: the error of that term, one of :data:`BC_METRICS` (see :func:`bc_error`):
        ``"mse"`` (default) or ``"heading_speed"``.
    :param bc_min_friends: the term weighs only the rows of USVs that see at least this many
        friends (valid rows of ``friends_mask``); the others learn from PPO's terms alone. 0
        (default): every row. With 8 at 12v6 a whole fleet keeps the teacher on about 95 % of its
        rows, while a fleet with 6 of 12 failed leaves the teacher behind; measured, that lost
        0.09-0.14 success with a broken fleet (docs/results.md section 48). ``learn()`` refuses
        a threshold above the friends set's capacity (it would turn the term off).
    :param bc_sparse_coef: with ``bc_min_friends`` K > 0, the weight of a second teacher term, the
        mean error over the rows of USVs that see *fewer* than K friends (a constant >= 0; 0,
        default: those rows leave the teacher, as above). ``bc_coef`` keeps weighing the other
        rows' mean, so ``bc_sparse_coef`` above ``bc_coef`` leans on the teacher harder where the
        fleet is thin (TensorBoard: ``train/bc_sparse_loss``). Refused without ``bc_min_friends``.
        Measured with K = 8 and W = 3 (docs/results.md section 49): +0.05 with a broken fleet, as
        the plain term, and 15-17 s slower on whole fleets.
    :param ppo_skip_failed: PPO's policy and entropy terms, its clip and KL statistics and the
        advantage normalisation skip the rows of failed USVs (True, default): a failed USV's action
        is ignored by the world, so its rows (about 40 % of a rollout with 6 of 12 failing) only
        add noise to the gradient. The value loss keeps them (their return, 0, is what the critic
        should predict at the bootstrap of a USV's failing step). Rollouts without failed rows
        train exactly as RecurrentPPO. False: every row, as before 2026-12-25, and what
        :meth:`load` gives a model saved before then (unless told otherwise), so that a resumed
        run keeps its update.
    :param ppo_dropout: keep dropout on in PPO's update (True, default, as every recorded run was
        trained). The rollout's log-probabilities are computed without dropout, so with dropout in
        the update the ratio differs from 1 before any step: with the shipped policy's dropout 0.1
        and clip 0.1, 0.33 of a rollout's rows are beyond the clip and 0.16 lose their policy
        gradient to it by the dropout's noise alone (``benchmarks/ppo_ratio_noise.py``,
        docs/results.md section 54).
        False: the update runs the dropout layers as identities (the standardisers still learn);
        dropout then acts only in the warm start's fits. Measured on a 1 M-step continuation of the
        shipped policy, False was 15 s slower than True with one seed and level with another
        (section 54).
    :param _init_setup_model: build the networks now.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        **RecurrentPPO.policy_aliases,
        "DPOMHPolicy": DPOMHPolicy,
    }

    def __init__(
        self,
        policy: str | type[RecurrentActorCriticPolicy] = "DPOMHPolicy",
        env: GymEnv | str | None = None,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 128,
        batch_size: int | None = 128,
        n_epochs: int = 10,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: float | Schedule = 0.2,
        clip_range_vf: float | Schedule | None = None,
        normalize_advantage: bool = True,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        target_kl: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        bc_coef: float | Schedule = 0.0,
        bc_metric: str = "mse",
        bc_min_friends: int = 0,
        bc_sparse_coef: float = 0.0,
        ppo_skip_failed: bool = True,
        ppo_dropout: bool = True,
        _init_setup_model: bool = True,
    ) -> None:
        for name, flag in (("ppo_skip_failed", ppo_skip_failed), ("ppo_dropout", ppo_dropout)):
            if not isinstance(flag, bool | np.bool_):
                raise ValueError(f"{name}={flag!r} must be a bool (true or false)")
        # SB3 checks none of these itself: n_steps=0 fails inside collect_rollouts, n_epochs=0 never learns.
        for name, value, low in (("n_steps", n_steps, 1), ("n_epochs", n_epochs, 1), ("batch_size", batch_size, 2)):
            if value is None and name == "batch_size":
                continue
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        self.ppo_skip_failed = bool(ppo_skip_failed)
        self.ppo_dropout = bool(ppo_dropout)
        #: Calls of train() begun (not saved): tells a checkpoint of an interrupt in an update's first
        #: epoch, when ``_n_updates`` has not moved yet, from one before the update.
        self.updates_begun = 0
        self.bc_metric = check_bc_metric(bc_metric)
        self.bc_min_friends = check_bc_min_friends(bc_min_friends)
        self.bc_sparse_coef = check_bc_sparse_coef(bc_sparse_coef, self.bc_min_friends)
        if callable(bc_coef):
            _check_bc_coef(bc_coef(1.0), "bc_coef(1.0)")
            self.bc_coef: float | Schedule = bc_coef
        else:
            self.bc_coef = _check_bc_coef(bc_coef, "bc_coef")
        self.teacher: Callable[..., np.ndarray] | None = None
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            target_kl=target_kl,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def _setup_model(self) -> None:
        if issubclass(self.policy_class, DPOMHPolicy) and not isinstance(self.observation_space, spaces.Dict):
            raise TypeError(
                f"{self.policy_class.__name__} needs a gymnasium.spaces.Dict observation space following "
                f"usvhunt_sb3.contract, got {type(self.observation_space).__name__}"
            )
        super()._setup_model()
        if self.bc_min_friends > 0 and not (
            isinstance(self.observation_space, spaces.Dict) and FRIENDS_MASK_KEY in self.observation_space.spaces
        ):
            raise ValueError(
                f"bc_min_friends={self.bc_min_friends} needs a {FRIENDS_MASK_KEY!r} key in the observation "
                "(usvhunt_sb3.contract); set it to 0 for this observation"
            )
        if isinstance(self.rollout_buffer, RecurrentDictRolloutBuffer):
            # Same buffer, plus room for teacher labels (unused while bc_coef is 0).
            self.rollout_buffer = TeacherRolloutBuffer(
                self.n_steps,
                self.observation_space,
                self.action_space,
                self.rollout_buffer.hidden_state_shape,
                self.device,
                gamma=self.gamma,
                gae_lambda=self.gae_lambda,
                n_envs=self.n_envs,
            )

    # ------------------------------------------------------------------ teacher regularisation
    def set_teacher(self, teacher: Callable[..., np.ndarray] | None) -> None:
        """Set (or clear) the teacher of the ``bc_coef`` term.

        :param teacher: batched ``teacher(actor_obs, episode_start=...) -> (n_envs, 2)``, e.g. a
            :class:`~usvhunt_sb3.policies.scripted.HeuristicPolicy`; it is not saved with the model.
        """
        if teacher is not None and not callable(teacher):
            raise TypeError(f"teacher must be callable, got {type(teacher).__name__}")
        self.teacher = teacher
        if teacher is not None and hasattr(teacher, "reset"):
            teacher.reset()

    def current_bc_coef(self, progress_remaining: float | None = None) -> float:
        """The behaviour-cloning weight: ``bc_coef``, or its schedule at the remaining progress.

        :param progress_remaining: where to read the schedule (default: the model's current progress).
        :raises ValueError: if a schedule returns a negative or non-finite weight.
        """
        if callable(self.bc_coef):
            progress = self._current_progress_remaining if progress_remaining is None else progress_remaining
            return _check_bc_coef(self.bc_coef(progress), "bc_coef schedule value")
        return self.bc_coef

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "teacher", "_rollout_has_failed", "updates_begun"]

    def collect_rollouts(self, env: Any, callback: Any, rollout_buffer: Any, n_rollout_steps: int) -> bool:
        """RecurrentPPO's rollout collection; then the teacher labels the rollout when ``bc_coef``
        or ``bc_sparse_coef`` is above 0.

        :param env: the VecEnv.
        :param callback: the callback.
        :param rollout_buffer: the buffer to fill.
        :param n_rollout_steps: steps per env.
        :return: False if a callback asked to stop.
        """
        result = super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        if not isinstance(rollout_buffer, TeacherRolloutBuffer):
            return result
        # Label when the update that follows will weigh the term: learn() advances the progress
        # between the rollout and train(), so read the schedule where train() will.
        after = 1.0 - float(self.num_timesteps) / float(max(self._total_timesteps, 1))
        if (self.current_bc_coef(after) > 0 or self.bc_sparse_coef > 0) and self.teacher is not None:
            rollout_buffer.label(self.teacher)  # finds the failed rows too
        elif self.ppo_skip_failed:
            rollout_buffer.mark_active()
        self._rollout_has_failed = self.ppo_skip_failed and rollout_buffer.active_known
        return result

    def train(self) -> None:
        """RecurrentPPO's update, plus ``bc_coef * ||mean - teacher||^2`` when the rollout is labelled,
        without the failed USVs' rows in the policy terms (``ppo_skip_failed``), and with dropout
        off if ``ppo_dropout`` is False.

        Without labels (``bc_coef`` 0 or no teacher) and without failed rows this is exactly
        :meth:`RecurrentPPO.train`.
        """
        self.updates_begun += 1
        with contextlib.nullcontext() if self.ppo_dropout else _dropout_off(self.policy):
            buffer = self.rollout_buffer
            labelled = isinstance(buffer, TeacherRolloutBuffer) and buffer.labelled
            if not labelled and not getattr(self, "_rollout_has_failed", False):
                super().train()
            else:
                self._train(labelled)

    def _train(self, labelled: bool) -> None:
        buffer = self.rollout_buffer
        bc_coef = self.current_bc_coef() if labelled else 0.0
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)
        clip_range_vf = None if self.clip_range_vf is None else self.clip_range_vf(self._current_progress_remaining)
        entropy_losses, pg_losses, value_losses, bc_losses, clip_fractions = [], [], [], [], []
        bc_rows: list[float] = []
        bc_sparse_losses: list[float] = []
        approx_kl_divs: list[float] = []
        continue_training = True
        loss = th.zeros(())
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for rollout_data in buffer.get(self.batch_size):
                observations = dict(rollout_data.observations)
                teacher_actions = observations.pop(TEACHER_KEY, None)
                mask = rollout_data.mask > 1e-8
                # the teacher terms skip failed USVs: their action is ignored, their label no signal
                active = observations.pop(TEACHER_ACTIVE_KEY, None)
                taught = mask if active is None else mask & (active > 0.5)
                # and so do the policy terms, with ppo_skip_failed (the value loss keeps every row)
                ppo_rows = taught if self.ppo_skip_failed else mask
                values, log_prob, entropy = self.policy.evaluate_actions(
                    observations, rollout_data.actions, rollout_data.lstm_states, rollout_data.episode_starts
                )
                mean = self.policy.last_distribution.distribution.mean
                values = values.flatten()
                advantages = rollout_data.advantages
                if self.normalize_advantage and int(ppo_rows.sum()) > 1:
                    advantages = (advantages - advantages[ppo_rows].mean()) / (advantages[ppo_rows].std() + 1e-8)
                ratio = th.exp(log_prob - rollout_data.old_log_prob)
                policy_loss_1 = advantages * ratio
                policy_loss_2 = advantages * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -_rows_mean(th.min(policy_loss_1, policy_loss_2), ppo_rows)
                pg_losses.append(policy_loss.item())
                clip_fractions.append(_rows_mean((th.abs(ratio - 1) > clip_range).float(), ppo_rows).item())
                if clip_range_vf is None:
                    values_pred = values
                else:
                    values_pred = rollout_data.old_values + th.clamp(
                        values - rollout_data.old_values, -clip_range_vf, clip_range_vf
                    )
                value_loss = th.mean(((rollout_data.returns - values_pred) ** 2)[mask])
                value_losses.append(value_loss.item())
                entropy_loss = -_rows_mean(-log_prob if entropy is None else entropy, ppo_rows)
                entropy_losses.append(entropy_loss.item())
                sparse_term = th.zeros(())
                bc_loss = th.zeros(())
                if teacher_actions is None:
                    pass
                elif self.bc_min_friends > 0:
                    # Only where the USV sees enough friends; the mean over those rows (0 if none).
                    friends = (observations[FRIENDS_MASK_KEY] > 0.5).sum(dim=-1)
                    rows = (taught & (friends >= self.bc_min_friends)).float()
                    bc_rows.append(rows.sum().item() / max(taught.sum().item(), 1))
                    error = bc_error(mean, teacher_actions, self.bc_metric)
                    bc_loss = (error * rows).sum() / rows.sum().clamp(min=1.0)
                    if self.bc_sparse_coef > 0:
                        sparse = taught.float() - rows  # active rows below the threshold
                        sparse_loss = (error * sparse).sum() / sparse.sum().clamp(min=1.0)
                        bc_sparse_losses.append(sparse_loss.item())
                        sparse_term = self.bc_sparse_coef * sparse_loss
                else:
                    error = bc_error(mean, teacher_actions, self.bc_metric)
                    bc_loss = (error * taught.float()).sum() / taught.float().sum().clamp(min=1.0)
                if teacher_actions is not None:
                    bc_losses.append(bc_loss.item())
                loss = (
                    policy_loss
                    + self.ent_coef * entropy_loss
                    + self.vf_coef * value_loss
                    + bc_coef * bc_loss
                    + sparse_term
                )
                with th.no_grad():
                    log_ratio = log_prob - rollout_data.old_log_prob
                    approx_kl_div = _rows_mean((th.exp(log_ratio) - 1) - log_ratio, ppo_rows).cpu().numpy()
                    approx_kl_divs.append(float(approx_kl_div))
                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                    break
                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
            self._n_updates += 1
            if not continue_training:
                break
        explained_var = explained_variance(buffer.values.flatten(), buffer.returns.flatten())
        self.logger.record("train/entropy_loss", np.mean(entropy_losses))
        self.logger.record("train/policy_gradient_loss", np.mean(pg_losses))
        self.logger.record("train/value_loss", np.mean(value_losses))
        if labelled:
            self.logger.record("train/bc_loss", np.mean(bc_losses))
            self.logger.record("train/bc_coef", bc_coef)
        if bc_rows:
            self.logger.record("train/bc_rows", np.mean(bc_rows))
        if bc_sparse_losses:
            self.logger.record("train/bc_sparse_loss", np.mean(bc_sparse_losses))
        self.logger.record("train/approx_kl", np.mean(approx_kl_divs))
        self.logger.record("train/clip_fraction", np.mean(clip_fractions))
        self.logger.record("train/loss", loss.item())
        self.logger.record("train/explained_variance", explained_var)
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
        if clip_range_vf is not None:
            self.logger.record("train/clip_range_vf", clip_range_vf)

    def learn(
        self: SelfDPOMHPPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "DPOMHPPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDPOMHPPO:
        """Train the model (RecurrentPPO's ``learn``; tensorboard runs are named ``DPOMHPPO_<n>``).

        :param total_timesteps: number of environment steps (over all envs) to train for.
        :param callback: callback(s) called at every step.
        :param log_interval: log every ``log_interval`` rollouts.
        :param tb_log_name: tensorboard run name.
        :param reset_num_timesteps: reset the timestep counter (and start a new tensorboard run).
        :param progress_bar: show a progress bar.
        :return: the trained model.
        :raises ValueError: if ``bc_min_friends`` exceeds the capacity of the friends set.
        """
        if self.bc_min_friends > 0 and isinstance(self.observation_space, spaces.Dict):
            capacity = int(self.observation_space.spaces[FRIENDS_MASK_KEY].shape[-1])
            if self.bc_min_friends > capacity:
                raise ValueError(
                    f"bc_min_friends={self.bc_min_friends} is out of range for this world: allowed 0..{capacity} "
                    f"(the capacity of {FRIENDS_MASK_KEY!r}); above it the teacher term weighs no row"
                )
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfDPOMHPPO],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        allow_capacity_change: bool = False,
        observation_space: spaces.Dict | None = None,
        **kwargs: Any,
    ) -> SelfDPOMHPPO:
        """Load a model; optionally onto an observation space with other set capacities ``K``.

        With ``allow_capacity_change=True`` and a target space (``env.observation_space``, or
        ``observation_space`` when no env is given) that differs from the saved one only in set
        capacities (see :func:`check_capacity_compatible`), the policy is rebuilt for the target space
        and the saved weights are loaded into it. This needs an extractor whose weights do not depend
        on ``K`` (the default FEB); otherwise loading fails with a shape-mismatch error.

        :param path: path (or file-like) of the saved zip.
        :param env: environment to attach (its spaces are checked against the saved ones).
        :param device: torch device.
        :param custom_objects: objects replacing saved ones (see SB3's ``load``).
        :param print_system_info: print the saved and current system info.
        :param force_reset: reset the env before training.
        :param allow_capacity_change: accept a target space whose set capacities differ.
        :param observation_space: target space when ``env`` is None (ignored otherwise).
        :param kwargs: attributes to override on the loaded model (see SB3's ``load``).
        :return: the loaded model.
        :raises ValueError: if the target space differs from the saved one beyond set capacities.
        """
        target_space = env.observation_space if env is not None else observation_space
        saved_keys: set[str] | None = None  # the saved data's attribute names, once read
        # SB3 checks an env's spaces itself; check here when the space must be replaced, or when only
        # ``observation_space`` was given (SB3 would not look at it).
        if target_space is not None and (allow_capacity_change or env is None):
            data, _, _ = load_from_zip_file(path, device=device, custom_objects=custom_objects, load_data=True)
            saved_keys = set(data or ())
            if isinstance(path, io.BufferedIOBase):
                path.seek(0)
            saved_space = None if data is None else data.get("observation_space")
            if saved_space is not None and saved_space != target_space:
                if not allow_capacity_change:
                    raise ValueError(
                        f"Observation spaces do not match: {saved_space} != {target_space} "
                        "(pass allow_capacity_change=True if only set capacities K differ)"
                    )
                check_capacity_compatible(saved_space, target_space)
                custom_objects = {**(custom_objects or {}), "observation_space": target_space}
        if saved_keys is None:
            saved_keys = set(saved_data_json(path))
        if "ppo_skip_failed" not in kwargs and "ppo_skip_failed" not in saved_keys:
            # Saved before the option: it trained on every row, and a resumed run goes on so.
            kwargs["ppo_skip_failed"] = False
        try:
            return super().load(
                path,
                env=env,
                device=device,
                custom_objects=custom_objects,
                print_system_info=print_system_info,
                force_reset=force_reset,
                **kwargs,
            )
        except RuntimeError as err:
            if allow_capacity_change and "size mismatch" in str(err):
                raise RuntimeError(
                    "the saved weights do not fit the new set capacities: the features extractor's weights "
                    f"depend on K (use one that does not, e.g. FEBExtractor). Original error: {err}"
                ) from err
            raise
