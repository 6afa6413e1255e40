"""Warm start of a recurrent actor-critic from a scripted teacher (behaviour cloning + DAgger).

PPO from scratch on 12v6 learns to approach evaders but, within a few million steps on a CPU, not
to close a ring around them (docs/results.md). The decentralised
:class:`~usvhunt_sb3.policies.scripted.HeuristicPolicy` reads only what a USV observes, so its
behaviour is representable by the actor; cloning it gives PPO a start that already captures, and
PPO then improves on it with the real reward. This module does the cloning:

1. :func:`collect` plays the VecEnv with the teacher (or, for DAgger, with the learner while the
   teacher labels every step) and records the actor's observations, the teacher's actions, the
   rewards and the episode boundaries as ``(T, S, ...)`` arrays (``S`` VecEnv slots);
2. :func:`fit` cuts each slot's timeline into whole episodes and trains, over full padded episode
   sequences (so the RNN starts every episode from a zero state, as in a rollout), the actor's mean
   action to the teacher's (MSE) and the critic to the discounted Monte-Carlo return;
3. :func:`pretrain` runs BC then DAgger rounds and sets the policy's log-std for fine-tuning.

``pretrain.teacher: bc_teacher`` labels with the ``bc_coef`` term's teacher instead (a saved model,
maybe with the guard or the hunt handover; built by :func:`usvhunt_sb3.train.make_bc_teacher`):
DAgger of a trained policy towards another, e.g. the policy with the handover (``steps: 0``).

With ``state_dir``, :func:`pretrain` saves its progress (the recordings once, the policy, the
optimiser and the random states after every epoch) so that an interrupted warm start (Ctrl-C, a
crash, a pre-empted job) resumes where it stopped: at most one epoch is lost, and the fit it
resumes ends with the weights of an uninterrupted one, bit for bit (on a CPU). Only the plays that
follow differ: the first one after a resume gets fresh worlds.

The environment steps the teacher and the learner play here are counted in the result
(``env_steps``): they are part of the sample cost of a warm-started run.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from .algos.dpomh.dpomh import BC_METRICS, bc_error
from .config import HuntConfig
from .contract import actor_view
from .envs.usv_hunt import observed_active
from .policies.scripted import HeuristicPolicy

__all__ = ["Demonstrations", "collect", "evaluate_bc", "fit", "pretrain", "PRETRAIN_DEFAULTS", "validate_pretrain"]

#: Defaults of the ``pretrain`` section of a zoo config (and :func:`pretrain`'s keyword arguments).
PRETRAIN_DEFAULTS: dict[str, Any] = {
    "teacher": "heuristic",
    "steps": 2000,  # world steps of teacher play (each step is n_envs * N transitions)
    "dagger_rounds": 2,
    "dagger_steps": 1000,  # world steps of learner play per DAgger round
    "epochs": 8,
    "batch_episodes": 32,
    "learning_rate": 1e-3,
    "vf_coef": 1.0,
    "log_std": -2.0,  # of the Gaussian actions handed to PPO
    "dagger_log_std": -1.2,  # of the learner while it plays the DAgger rounds (wider: more varied states)
    "bucket": False,  # minibatches of episodes of similar length (less padding; see fit)
    "on_init": False,  # with train's init_from: DAgger fine-tuning of the loaded weights (else skipped)
    "bc_metric": "mse",  # the fit's error of the mean action (see usvhunt_sb3.algos.dpomh.dpomh.bc_error)
}

#: ``pretrain.teacher`` values: the heuristic (``teacher_kwargs``), or the teacher of the ``bc_coef``
#: term (``teacher_model`` with ``teacher_guard`` / ``teacher_handover``; built by the caller).
PRETRAIN_TEACHERS = ("heuristic", "bc_teacher")

#: Base of the world seeds of the first learner play after a resume (fresh episodes rather than a
#: replay of the teacher's; clear of the evaluation seeds 10_000 + k and of PPO's resume seeds).
_RESUME_SEED_OFFSET = 2**30
#: Layout version of the files in a warm start's ``state_dir``.
_STATE_VERSION = 1


def validate_pretrain(section: Mapping[str, Any]) -> dict[str, Any]:
    """Check a ``pretrain`` section and fill in the defaults.

    :param section: user settings (keys of :data:`PRETRAIN_DEFAULTS`).
    :return: the complete, normalised settings.
    :raises ValueError: naming the field and its allowed range.
    """
    unknown = sorted(set(section) - set(PRETRAIN_DEFAULTS))
    if unknown:
        raise ValueError(f"pretrain: unknown key(s) {unknown}; valid keys: {list(PRETRAIN_DEFAULTS)}")
    out = {**PRETRAIN_DEFAULTS, **dict(section)}
    if out["teacher"] not in PRETRAIN_TEACHERS:
        raise ValueError(f"pretrain.teacher must be one of {list(PRETRAIN_TEACHERS)}, got {out['teacher']!r}")
    from .zoo import _as_float, _as_int  # the zoo's number checks, so the messages read alike

    for key, low in (("steps", 0), ("dagger_rounds", 0), ("dagger_steps", 1), ("epochs", 1), ("batch_episodes", 1)):
        out[key] = _as_int(f"pretrain.{key}", out[key], low)
    for key in ("learning_rate", "vf_coef"):
        out[key] = _as_float(f"pretrain.{key}", out[key], 0.0)
    for key in ("log_std", "dagger_log_std"):
        out[key] = _as_float(f"pretrain.{key}", out[key], -5.0, 1.0)
    for key in ("bucket", "on_init"):
        if not isinstance(out[key], bool):
            raise ValueError(f"pretrain.{key} must be true or false, got {out[key]!r}")
    if out["bc_metric"] not in BC_METRICS:
        raise ValueError(f"pretrain.bc_metric must be one of {list(BC_METRICS)}, got {out['bc_metric']!r}")
    if out["steps"] == 0 and out["dagger_rounds"] == 0:
        raise ValueError("pretrain.steps=0 (no teacher play) needs dagger_rounds >= 1: there is nothing to fit")
    return out


@dataclass
class Demonstrations:
    """Recorded play, time-major: ``T`` VecEnv steps of ``S`` slots.

    :param obs: ``{key: (T, S, ...)}`` observations (all keys, the critic's included).
    :param actions: ``(T, S, 2)`` the teacher's actions.
    :param starts: ``(T, S)`` True where a slot's episode starts with this observation.
    :param rewards: ``(T, S)`` rewards received after the step.
    :param dones: ``(T, S)`` True where the episode ended with the step.
    :param truncated: ``(T, S)`` True where that end was the time limit (``TimeLimit.truncated``):
        the return after it is unknown, so such an episode is not used to fit the critic. None (a
        recording made before 2026-12-25): every end counts as termination.
    """

    obs: dict[str, np.ndarray]
    actions: np.ndarray
    starts: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    truncated: np.ndarray | None = None

    def truncations(self) -> np.ndarray:
        """``truncated``, or all False when the recording has none."""
        return np.zeros_like(self.dones) if self.truncated is None else self.truncated

    @property
    def n_transitions(self) -> int:
        """Number of recorded transitions ``T * S``."""
        return int(self.actions.shape[0] * self.actions.shape[1])

    @staticmethod
    def concat(parts: list[Demonstrations]) -> Demonstrations:
        """Join recordings of the same length ``T`` side by side (along the slot axis).

        :param parts: recordings with equal ``T``.
        """
        return Demonstrations(
            obs={k: np.concatenate([p.obs[k] for p in parts], axis=1) for k in parts[0].obs},
            actions=np.concatenate([p.actions for p in parts], axis=1),
            starts=np.concatenate([p.starts for p in parts], axis=1),
            rewards=np.concatenate([p.rewards for p in parts], axis=1),
            dones=np.concatenate([p.dones for p in parts], axis=1),
            truncated=np.concatenate([p.truncations() for p in parts], axis=1),
        )


def collect(
    venv: VecEnv,
    teacher: Callable[..., np.ndarray],
    steps: int,
    learner: Any | None = None,
    deterministic: bool = False,
    progress: bool = False,
) -> Demonstrations:
    """Play ``steps`` VecEnv steps and record the teacher's action at every observation.

    :param venv: a VecEnv from :func:`~usvhunt_sb3.vec_env.make_vec_env` (reset here).
    :param teacher: batched ``teacher(actor_obs, episode_start=...) -> (S, 2)`` (e.g. a
        :class:`HeuristicPolicy`; it gets the actor's keys only).
    :param steps: VecEnv steps to play.
    :param learner: None: the teacher acts; else an SB3 recurrent model that acts (DAgger) while the
        teacher only labels.
    :param deterministic: the learner plays its mean action.
    :param progress: show a tqdm bar.
    :return: the recording.
    """
    obs = venv.reset()
    n = venv.num_envs
    rec_obs = {k: np.empty((steps, *v.shape), dtype=v.dtype) for k, v in obs.items()}
    actions = np.empty((steps, n, 2), dtype=np.float32)
    starts = np.empty((steps, n), dtype=bool)
    rewards = np.empty((steps, n), dtype=np.float32)
    dones = np.empty((steps, n), dtype=bool)
    truncated = np.zeros((steps, n), dtype=bool)
    start = np.ones(n, dtype=bool)
    state = None
    if hasattr(teacher, "reset"):
        teacher.reset()
    iterator: Any = range(steps)
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc="collect" if learner is None else "dagger", unit="step")
    for t in iterator:
        for k, v in obs.items():
            rec_obs[k][t] = v
        starts[t] = start
        label = np.asarray(teacher(actor_view(obs), episode_start=start))
        actions[t] = label
        if learner is None:
            act = label
        else:
            act, state = learner.predict(obs, state=state, episode_start=start, deterministic=deterministic)
        obs, reward, done, infos = venv.step(np.asarray(act))
        rewards[t] = reward
        dones[t] = done
        truncated[t] = [bool(d and info.get("TimeLimit.truncated", False)) for d, info in zip(done, infos, strict=True)]
        start = np.asarray(done, dtype=bool)
    return Demonstrations(rec_obs, actions, starts, rewards, dones, truncated)


def _episodes(demo: Demonstrations, gamma: float) -> tuple[list[tuple[int, int, int, bool]], np.ndarray]:
    """Whole-episode segments ``(slot, t0, length, complete)`` and the discounted returns ``(T, S)``.

    ``complete``: the episode terminated inside the recording (not cut by its end, nor truncated
    at the time limit), so its returns are known. A segment without one active USV's step (the
    padding of :func:`_append`) is left out.
    """
    t_len, n = demo.starts.shape
    returns = np.zeros((t_len, n), dtype=np.float32)
    running = np.zeros(n, dtype=np.float32)
    for t in range(t_len - 1, -1, -1):
        running = demo.rewards[t] + gamma * running * (~demo.dones[t])
        returns[t] = running
    ended = demo.dones & ~demo.truncations()
    active = observed_active(demo.obs, batch_ndim=2)
    segments = []
    for s in range(n):
        bounds = list(np.flatnonzero(demo.starts[:, s])) + [t_len]
        for t0, t1 in zip(bounds[:-1], bounds[1:], strict=True):
            if active[t0:t1, s].any():
                segments.append((s, int(t0), int(t1 - t0), bool(ended[t1 - 1, s])))
    return segments, returns


def _minibatches(lengths: np.ndarray, batch_episodes: int, rng: np.random.Generator, bucket: bool) -> list[np.ndarray]:
    """One epoch's minibatches: indices into ``lengths``, each segment exactly once.

    Without ``bucket`` the segments are shuffled and cut into batches. With it they are shuffled,
    sorted by length (stably, so equal lengths stay in random order), cut into batches of similar
    length, and the batches are shuffled: the padding to each batch's longest episode shrinks,
    at the price of batches that are not a uniform sample of episode lengths.
    """
    order = rng.permutation(len(lengths))
    if bucket:
        order = order[np.argsort(lengths[order], kind="stable")]
    batches = [order[b0 : b0 + batch_episodes] for b0 in range(0, len(order), batch_episodes)]
    if bucket:
        batches = [batches[i] for i in rng.permutation(len(batches))]
    return batches


def _features(
    extractor: th.nn.Module, flat_obs: dict[str, th.Tensor], idx: th.Tensor, valid: th.Tensor | None
) -> th.Tensor:
    """Features of the rows ``idx`` of ``flat_obs``; with ``valid`` (the positions in ``idx`` of real
    steps) only those rows are encoded and the padding gets zeros.

    Padding follows every real step of its sequence and is masked out of the losses, so its features
    reach no loss term; but an encoder also *learns* from what it sees in training mode (the FEB's
    running standardisers), and padding repeats the first recorded step of its slot. It is about 40 %
    of a warm start's minibatch steps (``padded_fraction``), and the minimap's CNN is ~90 % of its fit.
    """
    if valid is None:
        return extractor({k: v[idx] for k, v in flat_obs.items()})
    part = extractor({k: v[idx[valid]] for k, v in flat_obs.items()})
    return part.new_zeros((idx.numel(), part.shape[1])).index_copy(0, valid, part)


def _sequence_outputs(
    policy: Any,
    flat_obs: dict[str, th.Tensor],
    idx: th.Tensor,
    t_len: int,
    n_seq: int,
    valid: th.Tensor | None = None,
) -> tuple[th.Tensor, th.Tensor]:
    """Mean actions and values of a padded ``(T, n_seq)`` time-major batch, RNNs from zero states.

    ``idx`` picks the batch's ``T * n_seq`` rows of ``flat_obs``; ``valid``, the positions among them
    that are real steps (see :func:`_features`).
    """
    out = []
    for extractor, rnn, head in (
        (policy.pi_features_extractor, policy.lstm_actor, "pi"),
        (policy.vf_features_extractor, policy.lstm_critic, "vf"),
    ):
        feats = _features(extractor, flat_obs, idx, valid)
        if rnn is not None:
            inputs = feats.reshape(t_len, n_seq, -1)
            zeros = th.zeros(rnn.num_layers, n_seq, rnn.hidden_size, device=feats.device)
            latent, _ = policy._rnn_step(rnn, inputs, (zeros, zeros), fast_gru=getattr(policy, "fast_gru", False))
            latent = latent.reshape(t_len * n_seq, -1)
        else:
            latent = policy.critic(feats)
        if head == "pi":
            out.append(policy.action_net(policy.mlp_extractor.forward_actor(latent)))
        else:
            out.append(policy.value_net(policy.mlp_extractor.forward_critic(latent)).squeeze(-1))
    return out[0], out[1]


def _flatten(
    demo: Demonstrations, returns: np.ndarray, device: Any
) -> tuple[dict[str, th.Tensor], th.Tensor, th.Tensor]:
    """The recording as flat ``(T * S, ...)`` tensors: observations, teacher actions, returns.

    The teacher actions of failed USVs' rows are NaN: the BC term skips them (a failed USV's action
    is ignored, so its label is no signal; the heuristic would still chase remembered evaders there).
    """
    t_len, n = demo.starts.shape
    flat_obs = {k: th.as_tensor(v.reshape(t_len * n, *v.shape[2:]), device=device) for k, v in demo.obs.items()}
    actions = np.where(observed_active(demo.obs, batch_ndim=2)[..., None], demo.actions, np.nan)
    flat_act = th.as_tensor(actions.reshape(t_len * n, 2).astype(np.float32), device=device)
    flat_ret = th.as_tensor(returns.reshape(t_len * n), device=device)
    return flat_obs, flat_act, flat_ret


def _batch_losses(
    policy: Any,
    batch: list[tuple[int, int, int, bool]],
    n: int,
    flat_obs: dict[str, th.Tensor],
    flat_act: th.Tensor,
    flat_ret: th.Tensor,
    skip_padding: bool = True,
    bc_metric: str = "mse",
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """BC and value losses of one minibatch of episodes (padded to the longest), and their masks."""
    device = flat_act.device
    longest = max(seg[2] for seg in batch)
    steps = np.arange(longest)[:, None]
    t_idx = np.array([seg[1] for seg in batch])[None, :] + steps  # (L, B)
    valid = steps < np.array([seg[2] for seg in batch])[None, :]
    idx = np.where(valid, t_idx, 0) * n + np.array([seg[0] for seg in batch])[None, :]
    idx_t = th.as_tensor(idx.reshape(-1), device=device)
    valid_t = th.as_tensor(np.flatnonzero(valid.reshape(-1)), device=device) if skip_padding else None
    mean, value = _sequence_outputs(policy, flat_obs, idx_t, longest, len(batch), valid_t)
    mask = th.as_tensor(valid.reshape(-1), device=device, dtype=th.float32)
    vmask = mask * th.as_tensor(np.array([seg[3] for seg in batch] * longest), dtype=th.float32, device=device)
    target = flat_act[idx_t]
    taught = (mask > 0) & ~th.isnan(target[:, 0])  # real steps of active USVs (see _flatten)
    bmask = taught.float()
    bc = bc_error(mean[taught], target[taught], bc_metric).sum() / bmask.sum().clamp(min=1.0)
    vf = (((value - flat_ret[idx_t]) ** 2) * vmask).sum() / vmask.sum().clamp(min=1.0)
    return bc, vf, bmask, vmask, mask


def evaluate_bc(policy: Any, demo: Demonstrations, batch_episodes: int = 32, gamma: float = 0.99) -> dict[str, float]:
    """The losses :func:`fit` minimises, on a recording, without training (e.g. a held-out one).

    The policy runs in evaluation mode (no dropout) over whole episodes from zero RNN states, as
    in :func:`fit`.

    :param policy: the policy (as for :func:`fit`).
    :param demo: the recording.
    :param batch_episodes: episodes per forward pass (memory, not the result).
    :param gamma: discount of the returns.
    :return: ``bc_loss`` (the MSE of the mean action per transition of an active USV, whatever
        ``bc_metric`` a fit used) and ``value_loss`` (over the episodes that terminate inside the
        recording).
    """
    segments, returns = _episodes(demo, gamma)
    n = demo.starts.shape[1]
    flat_obs, flat_act, flat_ret = _flatten(demo, returns, policy.device)
    policy.set_training_mode(False)
    bc_sum = vf_sum = bc_n = vf_n = 0.0
    with th.no_grad():
        for b0 in range(0, len(segments), batch_episodes):
            bc, vf, mask, vmask, _ = _batch_losses(
                policy, segments[b0 : b0 + batch_episodes], n, flat_obs, flat_act, flat_ret
            )
            bc_sum += float(bc) * float(mask.sum())
            bc_n += float(mask.sum())
            vf_sum += float(vf) * float(vmask.sum())
            vf_n += float(vmask.sum())
    return {"bc_loss": bc_sum / max(bc_n, 1.0), "value_loss": vf_sum / max(vf_n, 1.0) if vf_n else math.nan}


def fit(
    policy: Any,
    demo: Demonstrations,
    epochs: int = 8,
    batch_episodes: int = 32,
    learning_rate: float = 1e-3,
    vf_coef: float = 1.0,
    gamma: float = 0.99,
    max_grad_norm: float = 1.0,
    seed: int = 0,
    progress: bool = False,
    bucket: bool = False,
    resume_state: Mapping[str, Any] | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
    skip_padding: bool = True,
    bc_metric: str = "mse",
) -> dict[str, float]:
    """Behaviour cloning of the actor's mean and Monte-Carlo regression of the critic.

    Each minibatch is ``batch_episodes`` whole slot-episodes, padded to the longest; padding is
    masked out of the losses. The critic is fitted only on episodes that end inside the recording
    (their return is known).

    :param policy: a :class:`~usvhunt_sb3.algos.dpomh.policies.DPOMHPolicy` (or any recurrent SB3
        policy with the same attributes).
    :param demo: the recording.
    :param epochs: passes over the episodes.
    :param batch_episodes: episodes per minibatch.
    :param learning_rate: Adam learning rate (a fresh optimiser, not the policy's).
    :param vf_coef: weight of the value loss.
    :param gamma: discount of the returns (use the PPO gamma).
    :param max_grad_norm: gradient clipping norm.
    :param seed: seed of the minibatch order.
    :param progress: show a tqdm bar over epochs.
    :param bucket: group episodes of similar length into a minibatch (less padding, so less
        compute per epoch; the batches' order is still random).
    :param resume_state: a state that ``on_epoch`` got from an interrupted call with the same
        arguments: the fit goes on after that epoch with the same optimiser moments, minibatch order
        and dropout draws (restoring the policy's parameters is the caller's part).
    :param on_epoch: called after every epoch with the state to resume from (``epoch``,
        ``optimiser``, ``rng``, ``torch_rng``, ``history``).
    :param skip_padding: encode only the real steps of a minibatch, not its padding: faster (the
        minimap's CNN is most of its fit), and the FEB's running standardisers no longer count the
        padding, copies of the first recorded step of each slot, as data. False: encode every step, the
        fit of versions before 2026-12-17 (bit for bit, for reproducing their results).
    :param bc_metric: the error of the mean action, ``"mse"`` or ``"heading_speed"``
        (:func:`~usvhunt_sb3.algos.dpomh.dpomh.bc_error`: the MSE pays an unsure student to shrink
        its action, a slower USV; ``heading_speed`` does not).
    :return: ``bc_loss`` and ``value_loss`` of the last epoch (transition-weighted means),
        and ``padded_fraction``, the share of the last epoch's minibatch steps that were padding.
    """
    segments, returns = _episodes(demo, gamma)
    lengths = np.array([seg[2] for seg in segments])
    n = demo.starts.shape[1]
    flat_obs, flat_act, flat_ret = _flatten(demo, returns, policy.device)
    optimiser = th.optim.Adam(policy.parameters(), lr=learning_rate)
    rng = np.random.default_rng(seed)
    policy.set_training_mode(True)
    history = {"bc_loss": math.nan, "value_loss": math.nan, "padded_fraction": math.nan}
    first_epoch = 0
    if resume_state is not None:
        optimiser.load_state_dict(resume_state["optimiser"])
        rng.bit_generator.state = resume_state["rng"]
        th.set_rng_state(resume_state["torch_rng"])  # dropout masks
        history = dict(resume_state["history"])
        first_epoch = int(resume_state["epoch"])
    iterator: Any = range(first_epoch, epochs)
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc="behaviour cloning", unit="epoch", initial=first_epoch, total=epochs)
    for epoch in iterator:
        bc_sum = vf_sum = bc_n = vf_n = real = 0.0
        computed = 0
        for chosen in _minibatches(lengths, batch_episodes, rng, bucket):
            batch = [segments[i] for i in chosen]
            bc, vf, mask, vmask, steps = _batch_losses(
                policy, batch, n, flat_obs, flat_act, flat_ret, skip_padding, bc_metric
            )
            loss = bc + vf_coef * vf
            optimiser.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(policy.parameters(), max_grad_norm)
            optimiser.step()
            bc_sum += float(bc.detach()) * float(mask.sum())
            bc_n += float(mask.sum())
            vf_sum += float(vf.detach()) * float(vmask.sum())
            vf_n += float(vmask.sum())
            real += float(steps.sum())
            computed += steps.numel()  # padded steps included
        history = {
            "bc_loss": bc_sum / max(bc_n, 1.0),
            "value_loss": vf_sum / max(vf_n, 1.0),
            "padded_fraction": 1.0 - real / max(computed, 1),
        }
        if progress:
            iterator.set_postfix(history)
        if on_epoch is not None:
            on_epoch(
                {
                    "epoch": epoch + 1,
                    "optimiser": optimiser.state_dict(),
                    "rng": rng.bit_generator.state,
                    "torch_rng": th.get_rng_state(),
                    "history": dict(history),
                }
            )
    policy.set_training_mode(False)
    return history


def pretrain(
    model: Any,
    config: HuntConfig,
    venv: VecEnv,
    seed: int = 0,
    progress: bool = False,
    verbose: int = 0,
    state_dir: str | Path | None = None,
    teacher_kwargs: Mapping[str, float] | None = None,
    expert: Callable[..., np.ndarray] | None = None,
    expert_record: Mapping[str, Any] | None = None,
    **settings: Any,
) -> dict[str, Any]:
    """Warm-start ``model``'s policy: BC on teacher play, then DAgger rounds on the learner's play.

    Each DAgger round plays the current (stochastic) learner, labels its observations with the
    teacher, and refits on everything recorded so far.

    :param model: a recurrent SB3 model (DPOMHPPO); its policy is trained in place.
    :param config: the world (the teacher reads its scales).
    :param venv: the VecEnv to play (reset by this function; the caller resets it again after).
    :param seed: seed of the fits.
    :param progress: tqdm bars.
    :param verbose: 1 prints a line per fit.
    :param state_dir: a folder for the progress (recordings, and after every epoch the policy, the
        optimiser and the random states). If it holds the progress of an interrupted call with the
        same settings and seed, the warm start resumes from it: a fit goes on after its last saved
        epoch, and the next DAgger round plays fresh worlds (seeds from ``2**30``). The folder is left
        in place, complete, for the caller to delete once the model is saved (it holds every
        recording: about 1.4 kB per transition at 12v6). None: nothing is saved.
    :param teacher_kwargs: keyword arguments of the teacher,
        :class:`~usvhunt_sb3.policies.scripted.HeuristicPolicy` (the zoo's ``teacher_kwargs``).
    :param expert: with ``teacher="bc_teacher"``, the teacher that labels (a batched
        ``expert(actor_obs, episode_start=...)`` with ``reset()``, e.g.
        :func:`usvhunt_sb3.train.make_bc_teacher`); must be None otherwise.
    :param expert_record: what ``expert`` is (e.g. its model's path and digest, the handover): part
        of the key of an interrupted warm start, and of the report (``bc_teacher``).
    :param settings: keys of :data:`PRETRAIN_DEFAULTS` (the zoo's ``pretrain`` section), checked
        by :func:`validate_pretrain`: ``teacher`` (``"heuristic"`` or ``"bc_teacher"``, see
        :data:`PRETRAIN_TEACHERS`), ``steps`` (VecEnv steps of
        teacher play), ``dagger_rounds`` (rounds after the first fit), ``dagger_steps`` (VecEnv
        steps of learner play per round), ``epochs`` (:func:`fit` epochs per fit),
        ``batch_episodes``, ``learning_rate`` and ``vf_coef`` (of the fits), ``log_std`` (given to
        the Gaussian actions afterwards: the clone is close to a deterministic teacher, and a small
        std keeps PPO's first rollouts on its track), ``dagger_log_std`` (of the learner while it
        plays the DAgger rounds), ``bucket`` (minibatches of similar episode lengths, see :func:`fit`),
        ``on_init`` (read by :func:`usvhunt_sb3.train.train`: run this warm start on ``init_from``'s
        weights too). ``steps=0`` skips the teacher's play: DAgger rounds only, from the policy as it
        is (the DAgger fine-tuning of a trained policy on its own states).
    :return: ``env_steps`` (transitions played, all slots, interrupted plays not counted twice),
        ``wall_time_s`` (summed over the interrupted parts), ``resumed`` (how many times it was
        resumed), per fit the losses (``fits``), the settings used, ``teacher_kwargs``,
        ``teacher_params`` (every parameter of the teacher, its defaults included) and
        ``skip_padding`` (True: the fits encode real steps only, see :func:`fit`; ``"mixed"``:
        resumed from a state saved by a version before that change, whose fits so far encoded the
        padding; absent in the reports of those versions).
    :raises ValueError: on a bad setting, naming it, or a ``state_dir`` of other settings or seed.
    """
    settings = validate_pretrain(settings)
    teacher_kwargs = dict(teacher_kwargs or {})
    start = time.perf_counter()
    policy = model.policy
    heuristic = HeuristicPolicy(config, **teacher_kwargs)
    if settings["teacher"] == "bc_teacher":
        if expert is None:
            raise ValueError("pretrain.teacher='bc_teacher' needs the teacher (expert=...): set teacher_model")
    elif expert is not None:
        raise ValueError(f"pretrain: an expert was given but pretrain.teacher is {settings['teacher']!r}")
    else:
        expert = heuristic
    # Another teacher is another warm start: an interrupted one resumes only with the same teacher,
    # keyed on every parameter so that a change of HeuristicPolicy's defaults counts too.
    key_settings = {**settings, "teacher_params": heuristic.params}
    if settings["teacher"] == "bc_teacher":
        from .zoo import to_plain

        key_settings["bc_teacher"] = to_plain(dict(expert_record or {}))
    fit_kw = dict(
        epochs=settings["epochs"],
        batch_episodes=settings["batch_episodes"],
        learning_rate=settings["learning_rate"],
        vf_coef=settings["vf_coef"],
        gamma=float(getattr(model, "gamma", 0.99)),
        progress=progress,
        bucket=settings["bucket"],
        bc_metric=settings["bc_metric"],
    )
    n_stages = settings["dagger_rounds"] + 1  # stage 0: teacher play and BC; stage k: DAgger round k
    store = None if state_dir is None else _WarmStartState(Path(state_dir), key_settings, seed)
    saved = None if store is None else store.load()
    fits: list[dict[str, float]] = []
    env_steps, first_stage, fit_state, resumed, earlier_s, recorded = 0, 0, None, 0, 0.0, False
    if store is not None and saved is None:
        store.clear()  # recordings of a start that did not get as far as saving its state
    if saved is not None:
        policy.load_state_dict(saved["policy"])
        fits, env_steps, first_stage = list(saved["fits"]), int(saved["env_steps"]), int(saved["stage"])
        fit_state, resumed, earlier_s = saved["fit"], int(saved["resumed"]) + 1, float(saved["wall_time_s"])
        recorded = bool(saved["recorded"])
        th.set_rng_state(saved["torch_rng"])  # a fit restarted from its first epoch draws the same dropout masks
        if verbose >= 1:
            where = f"epoch {fit_state['epoch']} of " if fit_state is not None else ""
            print(f"pretrain: resuming {store.path} at {where}stage {first_stage} of {n_stages}")
    demo: Demonstrations | None = None
    skip_teacher = settings["steps"] == 0  # stage 0 records and fits nothing
    if store is not None and first_stage < n_stages:
        for stage in range(int(skip_teacher), first_stage):
            part = store.recording(stage)
            if part is None:
                raise ValueError(f"pretrain: {store.path} lacks recording_{stage}.npz; delete the folder to start over")
            demo = part if demo is None else _append(demo, part)
    fresh_worlds = resumed > 0

    def save(stage: int, stage_recorded: bool, fit_now: dict[str, Any] | None) -> None:
        if store is not None:
            wall = earlier_s + time.perf_counter() - start
            store.save(policy, stage, stage_recorded, fit_now, fits, env_steps, resumed, wall)

    for stage in range(max(first_stage, int(skip_teacher)), n_stages):
        # Only a recording the state counts (an interruption between the two writes re-plays it).
        extra = store.recording(stage) if store is not None and recorded and stage == first_stage else None
        if extra is None:
            learner = None
            if stage > 0:
                learner = model
                with th.no_grad():
                    policy.log_std.fill_(settings["dagger_log_std"])
                if fresh_worlds:
                    # The VecEnv was rebuilt with the run's seed: do not replay the teacher's worlds.
                    model.set_random_seed(seed + _RESUME_SEED_OFFSET + stage)
                    venv.seed(seed + _RESUME_SEED_OFFSET + stage)
            fresh_worlds = False
            steps = settings["steps"] if stage == 0 else settings["dagger_steps"]
            extra = collect(venv, expert, steps, learner=learner, progress=progress)
            env_steps += extra.n_transitions
            if store is not None:
                store.save_recording(stage, extra)
                save(stage, True, None)
        # DAgger: pad the shorter recording's time axis by splitting the other into chunks.
        demo = extra if demo is None else _append(demo, extra)
        on_epoch = None if store is None else (lambda state, stage=stage: save(stage, True, state))
        fits.append(fit(policy, demo, seed=seed + stage, resume_state=fit_state, on_epoch=on_epoch, **fit_kw))
        fit_state = None
        save(stage + 1, False, None)
        if verbose >= 1:
            what = (
                f"BC on {demo.n_transitions} teacher" if stage == 0 else f"DAgger round {stage}: {demo.n_transitions}"
            )
            print(f"pretrain: {what} transitions: {fits[-1]}")
    with th.no_grad():
        policy.log_std.fill_(settings["log_std"])
    wall = earlier_s + time.perf_counter() - start
    out = {"env_steps": int(env_steps), "wall_time_s": wall, "resumed": resumed, "fits": fits, **settings}
    # Which fit (see fit): a state saved by a version before the change resumed with the new one.
    out["skip_padding"] = True if store is None or store.all_new_fit else "mixed"
    out = {**out, "teacher_kwargs": teacher_kwargs, "teacher_params": heuristic.params}
    if settings["teacher"] == "bc_teacher":
        out["bc_teacher"] = key_settings["bc_teacher"]
    return out


class _WarmStartState:
    """The files of a resumable :func:`pretrain`: ``state.pt`` (policy, stage, fit state, report so
    far) and one ``recording_<stage>.npz`` per stage. Every file is written to a temporary name and
    renamed, so an interruption mid-write leaves the previous state."""

    def __init__(self, path: Path, settings: Mapping[str, Any], seed: int) -> None:
        self.path = path
        self.key = {"version": _STATE_VERSION, "seed": int(seed), "settings": dict(settings)}
        #: False once resumed from a state saved before fits skipped padding (its fits: the old fit).
        self.all_new_fit = True

    def load(self) -> dict[str, Any] | None:
        file = self.path / "state.pt"
        if not file.is_file():
            return None
        try:
            state = th.load(file, map_location="cpu", weights_only=True)
        except Exception as err:  # a truncated or foreign file
            raise ValueError(f"pretrain: cannot read the saved warm start {file} ({err}); delete {self.path}") from err
        saved_key = dict(state["key"])
        saved_settings = dict(saved_key.get("settings", {}))
        if saved_settings and "bc_metric" not in saved_settings:
            saved_settings["bc_metric"] = "mse"  # a state saved before the option: its fits were MSE
            saved_key["settings"] = saved_settings
        if isinstance(saved_settings.get("teacher_params"), dict):
            # A teacher parameter added since the state was saved reads at the value it had then.
            saved_settings["teacher_params"] = HeuristicPolicy.complete_params(saved_settings["teacher_params"])
            saved_key["settings"] = saved_settings
        differ = sorted(k for k in set(self.key) | set(saved_key) if self.key.get(k) != saved_key.get(k))
        if "settings" in differ:
            a, b = self.key["settings"], saved_settings
            for k in sorted(set(a) | set(b)):
                if a.get(k) == b.get(k):
                    continue
                ta, tb = a.get(k), b.get(k)
                if k == "teacher_params" and isinstance(ta, dict) and isinstance(tb, dict):
                    differ += [
                        f"pretrain.teacher_params.{p} (saved {tb.get(p, 'absent')}, now {ta.get(p, 'absent')})"
                        for p in sorted(set(ta) | set(tb))
                        if ta.get(p) != tb.get(p)
                    ]
                else:
                    differ.append(f"pretrain.{k}")
        if differ:
            raise ValueError(
                f"pretrain: the saved warm start in {self.path} differs in {differ}; resume with the "
                f"settings it was started with, or delete {self.path} to start over"
            )
        self.all_new_fit = bool(state.get("skip_padding", False))
        return state

    def save(
        self,
        policy: Any,
        stage: int,
        recorded: bool,
        fit_state: dict[str, Any] | None,
        fits: list[dict[str, float]],
        env_steps: int,
        resumed: int,
        wall_time_s: float,
    ) -> None:
        state = {
            "key": self.key,
            "policy": policy.state_dict(),
            "stage": int(stage),
            "recorded": bool(recorded),
            "fit": fit_state,
            "fits": list(fits),
            "env_steps": int(env_steps),
            "resumed": int(resumed),
            "wall_time_s": float(wall_time_s),
            "torch_rng": th.get_rng_state(),
            "skip_padding": self.all_new_fit,
        }
        self.path.mkdir(parents=True, exist_ok=True)
        tmp = self.path / "state.pt.partial"
        th.save(state, tmp)
        os.replace(tmp, self.path / "state.pt")

    def clear(self) -> None:
        for file in self.path.glob("recording_*.npz"):
            file.unlink()

    def save_recording(self, stage: int, demo: Demonstrations) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        arrays = {"actions": demo.actions, "starts": demo.starts, "rewards": demo.rewards, "dones": demo.dones}
        arrays["truncated"] = demo.truncations()
        arrays.update({f"obs.{k}": v for k, v in demo.obs.items()})
        tmp = self.path / f"recording_{stage}.partial.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, self.path / f"recording_{stage}.npz")

    def recording(self, stage: int) -> Demonstrations | None:
        file = self.path / f"recording_{stage}.npz"
        if not file.is_file():
            return None
        with np.load(file) as data:
            obs = {k[4:]: data[k] for k in data.files if k.startswith("obs.")}
            truncated = data["truncated"] if "truncated" in data.files else None  # older recordings lack it
            return Demonstrations(obs, data["actions"], data["starts"], data["rewards"], data["dones"], truncated)


def _append(a: Demonstrations, b: Demonstrations) -> Demonstrations:
    """Join two recordings of possibly different lengths: the longer is cut to the shorter's length
    in chunks laid side by side (each chunk's first step is marked as an episode start). A last,
    shorter chunk is padded to that length with an all-zero episode (a failed USV's observation),
    which :func:`_episodes` leaves out: no recorded step is lost."""
    t = min(a.starts.shape[0], b.starts.shape[0])

    def cut(v: np.ndarray, t0: int, fill: Any = 0) -> np.ndarray:
        part = v[t0 : t0 + t]
        if len(part) == t:
            return part
        return np.concatenate([part, np.full((t - len(part), *v.shape[1:]), fill, dtype=v.dtype)])

    def chunks(d: Demonstrations) -> list[Demonstrations]:
        parts = []
        for t0 in range(0, d.starts.shape[0], t):
            starts = cut(d.starts, t0, True).copy()
            starts[0] = True
            parts.append(
                Demonstrations(
                    {k: cut(v, t0) for k, v in d.obs.items()},
                    cut(d.actions, t0),
                    starts,
                    cut(d.rewards, t0),
                    cut(d.dones, t0, False),
                    cut(d.truncations(), t0, False),
                )
            )
        return parts

    return Demonstrations.concat(chunks(a) + chunks(b))
