"""Recurrent actor-critic policy of DPOMH-PPO (Xia et al., 2023).

Paper structure, for the actor and (separately) the critic::

    obs -> FEB -> pre-RNN MLP (two FC layers) -> GRU -> [net_arch MLP] -> Gaussian head / V

sb3-contrib's :class:`RecurrentActorCriticPolicy` runs ``features -> LSTM -> mlp_extractor``; the
pre-RNN MLP is therefore folded into the features extractor (:class:`PreRNNEncoder`), which keeps all
of sb3-contrib's forward / evaluate / predict code unchanged, and ``net_arch`` (after the RNN)
defaults to empty.

Centralised training, decentralised execution: the actor's encoder only ever receives the local
keys (those for which :func:`~usvhunt_sb3.contract.is_critic_key` is false), so the policy can act
from local observations alone; the critic's encoder also reads the ``global_*`` keys when
``centralised_critic=True``.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from typing import Any

import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentMultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, create_mlp
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from usvhunt_sb3.algos.dpomh.fast_gru import fast_gru_applies, fast_gru_forward
from usvhunt_sb3.contract import is_critic_key
from usvhunt_sb3.extractors.feb import FEBExtractor

__all__ = ["RNN_TYPES", "DPOMHPolicy", "PreRNNEncoder"]

#: Recurrent cell types accepted by :class:`DPOMHPolicy` (``rnn_type``).
RNN_TYPES = ("gru", "lstm")

RNNState = tuple[th.Tensor, th.Tensor]


def _accepts_kwarg(cls: type, name: str) -> bool:
    """Whether ``cls(...)`` has an explicitly named parameter ``name`` (``**kwargs`` does not count)."""
    try:
        params = inspect.signature(cls.__init__).parameters
    except (TypeError, ValueError):
        return False
    return name in params and params[name].kind in (
        inspect.Parameter.POSITIONAL_OR_KEYWORD,
        inspect.Parameter.KEYWORD_ONLY,
    )


def _widths(name: str, value: Any) -> list[int]:
    """Layer widths: a list of integers >= 1 (e.g. ``[128, 128]``; ``[]``: no layer)."""
    ok = isinstance(value, (list, tuple)) and all(
        isinstance(w, int) and not isinstance(w, bool) and w >= 1 for w in value
    )
    if not ok:
        raise ValueError(f"{name} must be a list of layer widths, integers >= 1 (e.g. [128, 128]), got {value!r}")
    return [int(w) for w in value]


class PreRNNEncoder(BaseFeaturesExtractor):
    """A features extractor restricted to some observation keys, followed by the pre-RNN MLP.

    Only the keys in ``keys`` are ever passed to the inner extractor, so an encoder built without
    the ``global_*`` keys cannot read them, whatever the inner extractor class does. When the inner
    class accepts ``exclude_critic_keys`` (like :class:`~usvhunt_sb3.extractors.feb.FEBExtractor`)
    it is built on the full space with that flag (so user ``exclude_keys`` naming global keys stay
    valid); otherwise it is built on the sub-Dict of ``keys``.

    :param observation_space: the full Dict observation space.
    :param extractor_class: inner features extractor class (takes ``(observation_space, **kwargs)``).
    :param extractor_kwargs: keyword arguments for ``extractor_class``.
    :param keys: the observation keys this encoder may read (sets, masks and flat keys).
    :param pre_rnn_arch: widths of the fully connected layers applied after the extractor; each layer
        is followed by ``activation_fn``. Empty: the extractor's features go straight to the RNN.
    :param activation_fn: activation class of the pre-RNN MLP.
    :param role: ``"pi"`` (actor) or ``"vf"`` (critic), for introspection only.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        extractor_class: type[BaseFeaturesExtractor],
        extractor_kwargs: dict[str, Any],
        keys: Sequence[str],
        pre_rnn_arch: Sequence[int],
        activation_fn: type[nn.Module] = nn.ReLU,
        role: str = "pi",
    ) -> None:
        allowed = set(keys)
        keys = [k for k in observation_space.spaces if k in allowed]
        if not keys:
            raise ValueError(f"the {role} encoder has no observation key to read")
        drops_critic_keys = any(is_critic_key(k) for k in observation_space.spaces) and not any(
            is_critic_key(k) for k in keys
        )
        kwargs = dict(extractor_kwargs)
        if drops_critic_keys and _accepts_kwarg(extractor_class, "exclude_critic_keys"):
            inner_space = observation_space
            kwargs["exclude_critic_keys"] = True
        else:
            inner_space = spaces.Dict({k: observation_space.spaces[k] for k in keys})
        extractor = extractor_class(inner_space, **kwargs)
        layers = create_mlp(extractor.features_dim, -1, list(pre_rnn_arch), activation_fn)
        features_dim = int(pre_rnn_arch[-1]) if len(pre_rnn_arch) > 0 else extractor.features_dim
        super().__init__(observation_space, features_dim=features_dim)
        self.keys = keys
        self.role = role
        self.extractor = extractor
        self.pre_rnn = nn.Sequential(*layers)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        """Encode the allowed keys of ``observations`` (other keys may be absent).

        :param observations: batched, preprocessed observation tensors.
        :return: features of shape ``(B, features_dim)``.
        """
        return self.pre_rnn(self.extractor({k: observations[k] for k in self.keys}))


class DPOMHPolicy(RecurrentMultiInputActorCriticPolicy):
    """DPOMH recurrent actor-critic: FEB -> FC -> GRU -> Gaussian head, and FEB -> FC -> GRU -> V.

    Actor and critic have separate encoders and RNNs. The actor reads only local keys; the critic
    also reads the ``global_*`` keys when ``centralised_critic`` is true (the paper's DPOMH), and
    not otherwise (the paper's independent-learning baseline). :meth:`predict` therefore works on
    observations that lack the global keys.

    RNN states keep sb3-contrib's ``(h, c)`` layout so that :class:`~sb3_contrib.RecurrentPPO`'s
    rollout buffer and :class:`~sb3_contrib.common.recurrent.type_aliases.RNNStates` work unchanged;
    with a GRU, ``c`` is a dummy that is always zero. The ``lstm_*`` parameter names are sb3-contrib's
    and apply to the GRU too.

    Sequences are processed with one RNN call over the whole padded batch (see
    :meth:`_process_sequence`); :meth:`_process_sequence_loop` is the per-timestep reference.

    :param observation_space: a Dict observation space following :mod:`usvhunt_sb3.contract`.
    :param action_space: action space.
    :param lr_schedule: learning rate schedule.
    :param net_arch: MLP after the RNN (list, or ``dict(pi=..., vf=...)``); default ``[]`` (the
        paper's heads read the GRU output directly).
    :param activation_fn: activation of the pre-RNN and post-RNN MLPs; default ReLU (as in the FEB and
        common MARL PPO practice, e.g. MAPPO).
    :param ortho_init: orthogonal initialisation of the encoders, MLPs and heads (not of the RNNs,
        as in sb3-contrib).
    :param use_sde: use gSDE instead of a state-independent Gaussian std.
    :param log_std_init: initial log std of the Gaussian head.
    :param full_std: see :class:`~stable_baselines3.common.policies.ActorCriticPolicy`.
    :param use_expln: see :class:`~stable_baselines3.common.policies.ActorCriticPolicy`.
    :param squash_output: see :class:`~stable_baselines3.common.policies.ActorCriticPolicy`.
    :param features_extractor_class: inner extractor of each encoder (default
        :class:`~usvhunt_sb3.extractors.feb.FEBExtractor`, embed 32 per pooled embedding). Any class
        taking ``(observation_space, **features_extractor_kwargs)`` works; ``exclude_critic_keys`` is
        passed only if the class names it, otherwise it gets the sub-space of the keys it may read.
    :param features_extractor_kwargs: keyword arguments for ``features_extractor_class`` (same for the
        actor and the critic).
    :param share_features_extractor: must be False (the actor must not see the global state).
    :param normalize_images: see :class:`~stable_baselines3.common.policies.ActorCriticPolicy`.
    :param optimizer_class: optimizer class.
    :param optimizer_kwargs: optimizer keyword arguments (excluding the learning rate).
    :param lstm_hidden_size: hidden size of the RNN (GRU or LSTM); default 128.
    :param n_lstm_layers: number of RNN layers; default 1.
    :param shared_lstm: must be False (encoders are not shared).
    :param enable_critic_lstm: give the critic its own RNN (paper: yes); if False the critic is
        feed-forward (a linear layer to ``lstm_hidden_size``).
    :param lstm_kwargs: extra keyword arguments for the ``nn.GRU`` / ``nn.LSTM`` constructor.
    :param rnn_type: ``"gru"`` (paper, default) or ``"lstm"``.
    :param centralised_critic: the critic reads the ``global_*`` keys (DPOMH) or not (IL baseline).
    :param pre_rnn_arch: widths of the FC layers between the extractor and the RNN, a list (same for
        both) or ``dict(pi=..., vf=...)``; default ``[128, 128]`` (the paper's two-layer FC).
    :param fast_sequence: use the single-call sequence path when its precondition holds.
    :param fast_gru: in that path, run a GRU through
        :func:`~usvhunt_sb3.algos.dpomh.fast_gru.fast_gru_forward` (same outputs as ``nn.GRU``, a
        hand-written backward) when :func:`~usvhunt_sb3.algos.dpomh.fast_gru.fast_gru_applies`
        (1-layer unidirectional GRU, CPU, grad mode on, more than one time step): PyTorch has no
        fused CPU training kernel for ``nn.GRU``, so training is several times slower than with an
        LSTM otherwise. False always calls the module. No effect on an LSTM.
    :raises TypeError: if ``observation_space`` is not a Dict space.
    :raises ValueError: on an unknown ``rnn_type`` or incompatible sharing options.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        ortho_init: bool = True,
        use_sde: bool = False,
        log_std_init: float = 0.0,
        full_std: bool = True,
        use_expln: bool = False,
        squash_output: bool = False,
        features_extractor_class: type[BaseFeaturesExtractor] = FEBExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        share_features_extractor: bool = False,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        lstm_hidden_size: int = 128,
        n_lstm_layers: int = 1,
        shared_lstm: bool = False,
        enable_critic_lstm: bool = True,
        lstm_kwargs: dict[str, Any] | None = None,
        rnn_type: str = "gru",
        centralised_critic: bool = True,
        pre_rnn_arch: Sequence[int] | dict[str, Sequence[int]] = (128, 128),
        fast_sequence: bool = True,
        fast_gru: bool = True,
    ) -> None:
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(
                "DPOMHPolicy needs a gymnasium.spaces.Dict observation space following "
                "usvhunt_sb3.contract (sets NAME + NAME_mask, flat keys, global_* critic keys), "
                f"got {type(observation_space).__name__}"
            )
        if not isinstance(centralised_critic, bool):
            raise ValueError(f"centralised_critic must be a bool, got {centralised_critic!r}")
        if features_extractor_kwargs is not None and not isinstance(features_extractor_kwargs, Mapping):
            raise ValueError(
                f"features_extractor_kwargs must be a mapping of keyword arguments, got {features_extractor_kwargs!r}"
            )
        extractor_ok = isinstance(features_extractor_class, type) and issubclass(
            features_extractor_class, BaseFeaturesExtractor
        )
        if not extractor_ok:
            raise ValueError(
                "features_extractor_class must be a BaseFeaturesExtractor subclass (e.g. "
                f"usvhunt_sb3.extractors.FEBExtractor), got {features_extractor_class!r}"
            )
        if centralised_critic and (features_extractor_kwargs or {}).get("exclude_critic_keys"):
            raise ValueError(
                "features_extractor_kwargs.exclude_critic_keys=True would hide the global_* keys from the "
                "centralised critic; the actor never reads them anyway. For a critic on local keys set "
                "centralised_critic=False (the il baseline)."
            )
        if isinstance(lstm_hidden_size, bool) or not isinstance(lstm_hidden_size, int) or lstm_hidden_size < 1:
            raise ValueError(f"lstm_hidden_size must be an integer >= 1, got {lstm_hidden_size!r}")
        if not isinstance(rnn_type, str) or rnn_type.lower() not in RNN_TYPES:
            raise ValueError(f"unknown rnn_type {rnn_type!r}; allowed values: {list(RNN_TYPES)}")
        if share_features_extractor:
            raise ValueError(
                "DPOMHPolicy needs share_features_extractor=False: the actor must not see the critic's global keys"
            )
        if shared_lstm:
            raise ValueError("DPOMHPolicy does not support shared_lstm=True (actor and critic have separate encoders)")
        if isinstance(pre_rnn_arch, dict):
            unknown = set(pre_rnn_arch) - {"pi", "vf"}
            if unknown:
                raise ValueError(f"pre_rnn_arch dict keys must be 'pi' and/or 'vf', got {sorted(unknown)}")
            arch = {role: _widths(f"pre_rnn_arch[{role!r}]", pre_rnn_arch.get(role, [])) for role in ("pi", "vf")}
        else:
            arch = {role: _widths("pre_rnn_arch", pre_rnn_arch) for role in ("pi", "vf")}

        self.rnn_type = rnn_type.lower()
        self.centralised_critic = centralised_critic
        self.pre_rnn_arch = pre_rnn_arch
        self._pre_rnn_arch = arch
        self.fast_sequence = fast_sequence
        self.fast_gru = fast_gru
        # ActorCriticPolicy.__init__ calls make_features_extractor() twice: actor first, then critic.
        self._n_encoders_built = 0
        self._encoder_activation_fn = activation_fn
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=[] if net_arch is None else net_arch,
            activation_fn=activation_fn,
            ortho_init=ortho_init,
            use_sde=use_sde,
            log_std_init=log_std_init,
            full_std=full_std,
            use_expln=use_expln,
            squash_output=squash_output,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            share_features_extractor=False,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            lstm_hidden_size=lstm_hidden_size,
            n_lstm_layers=n_lstm_layers,
            shared_lstm=False,
            enable_critic_lstm=enable_critic_lstm,
            lstm_kwargs=lstm_kwargs,
        )
        if (self.pi_features_extractor.role, self.vf_features_extractor.role) != ("pi", "vf"):
            raise RuntimeError("unexpected encoder construction order in ActorCriticPolicy.__init__")

        # The parent built LSTMs with the actor's features_dim; rebuild with the requested cell and the
        # critic's own input size (which differs from the actor's when pre_rnn_arch is empty).
        self.lstm_hidden_size = lstm_hidden_size
        self.n_lstm_layers = n_lstm_layers
        self.lstm_actor = self._make_rnn(self.pi_features_extractor.features_dim)
        vf_dim = self.vf_features_extractor.features_dim
        if self.lstm_critic is not None:
            self.lstm_critic = self._make_rnn(vf_dim)
        elif self.critic is not None:
            self.critic = nn.Linear(vf_dim, lstm_hidden_size)
        # Re-create the optimizer so it holds the rebuilt modules' parameters.
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_action_dist_from_latent(self, latent_pi: th.Tensor) -> Any:
        # Kept so that DPOMHPPO's behaviour-cloning term can read the mean of the last evaluation.
        self.last_distribution = super()._get_action_dist_from_latent(latent_pi)
        return self.last_distribution

    # ------------------------------------------------------------------ construction hooks
    def _make_rnn(self, input_size: int) -> nn.GRU | nn.LSTM:
        rnn_cls = nn.GRU if self.rnn_type == "gru" else nn.LSTM
        return rnn_cls(input_size, self.lstm_hidden_size, num_layers=self.n_lstm_layers, **self.lstm_kwargs)

    def encoder_keys(self, role: str) -> list[str]:
        """Observation keys read by the actor (``"pi"``) or the critic (``"vf"``).

        :param role: ``"pi"`` or ``"vf"``.
        :return: the keys, in observation-space order.
        """
        keys = list(self.observation_space.spaces)
        if role == "vf" and self.centralised_critic:
            return keys
        return [k for k in keys if not is_critic_key(k)]

    def make_features_extractor(self) -> PreRNNEncoder:
        """Build the next encoder: the actor's on the first call, the critic's on the second.

        :return: a :class:`PreRNNEncoder`.
        """
        role = "pi" if self._n_encoders_built == 0 else "vf"
        self._n_encoders_built += 1
        return PreRNNEncoder(
            self.observation_space,
            self.features_extractor_class,
            self.features_extractor_kwargs,
            keys=self.encoder_keys(role),
            pre_rnn_arch=self._pre_rnn_arch[role],
            activation_fn=self._encoder_activation_fn,
            role=role,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                share_features_extractor=False,
                lstm_hidden_size=self.lstm_hidden_size,
                n_lstm_layers=self.n_lstm_layers,
                enable_critic_lstm=self.enable_critic_lstm,
                lstm_kwargs=self.lstm_kwargs,
                rnn_type=self.rnn_type,
                centralised_critic=self.centralised_critic,
                pre_rnn_arch=self.pre_rnn_arch,
                fast_sequence=self.fast_sequence,
                fast_gru=self.fast_gru,
            )
        )
        return data

    # ------------------------------------------------------------------ sequence processing
    @staticmethod
    def _rnn_step(
        rnn: nn.Module, inputs: th.Tensor, states: RNNState, fast_gru: bool = False
    ) -> tuple[th.Tensor, RNNState]:
        """One RNN call on ``(T, n_seq, F)`` inputs with ``(h, c)`` states (``c`` is a dummy for a GRU).

        :param rnn: the RNN module.
        :param inputs: ``(T, n_seq, F)``.
        :param states: ``(h, c)``, each ``(n_layers, n_seq, hidden)``.
        :param fast_gru: use :func:`~usvhunt_sb3.algos.dpomh.fast_gru.fast_gru_forward` where it applies.
        :return: outputs ``(T, n_seq, hidden)`` and the final ``(h, c)``.
        """
        if isinstance(rnn, nn.GRU):
            if fast_gru and fast_gru_applies(rnn, inputs):
                output, h = fast_gru_forward(rnn, inputs, states[0])
            else:
                output, h = rnn(inputs, states[0])
            return output, (h, th.zeros_like(h))
        output, (h, c) = rnn(inputs, states)
        return output, (h, c)

    def _process_sequence(  # type: ignore[override]
        self,
        features: th.Tensor,
        lstm_states: RNNState,
        episode_starts: th.Tensor,
        lstm: nn.Module,
    ) -> tuple[th.Tensor, RNNState]:
        """Run the RNN over a padded batch of sequences with one call.

        RecurrentPPO's buffer cuts sequences at episode starts, so within a sequence an episode can
        only start at ``t = 0``: resetting the initial state of the sequences that start an episode,
        then running the RNN once over ``(T, n_seq, F)``, gives exactly the per-timestep semantics of
        :meth:`_process_sequence_loop`. If an episode start is found after ``t = 0`` (data not from
        the buffer), or ``fast_sequence`` is False, the loop is used instead.

        :param features: ``(n_seq * T, features_dim)``, sequence-major.
        :param lstm_states: ``(h, c)``, each ``(n_layers, n_seq, hidden)``.
        :param episode_starts: ``(n_seq * T,)``; 1 where an episode starts (state reset).
        :param lstm: the actor's or the critic's RNN.
        :return: RNN outputs ``(n_seq * T, hidden)`` and the final ``(h, c)``.
        """
        n_seq = lstm_states[0].shape[1]
        starts = episode_starts.reshape((n_seq, -1)).swapaxes(0, 1)  # (T, n_seq)
        if not self.fast_sequence or (starts.shape[0] > 1 and bool(th.any(starts[1:] != 0.0))):
            return self._process_sequence_loop(features, lstm_states, episode_starts, lstm)
        inputs = features.reshape((n_seq, -1, lstm.input_size)).swapaxes(0, 1)  # (T, n_seq, F)
        keep = (1.0 - starts[0]).view(1, n_seq, 1)
        h0, c0 = keep * lstm_states[0], keep * lstm_states[1]
        output, states = self._rnn_step(lstm, inputs, (h0, c0), fast_gru=self.fast_gru)
        return th.flatten(output.transpose(0, 1), start_dim=0, end_dim=1), states

    def _process_sequence_loop(
        self,
        features: th.Tensor,
        lstm_states: RNNState,
        episode_starts: th.Tensor,
        lstm: nn.Module,
    ) -> tuple[th.Tensor, RNNState]:
        """Reference per-timestep RNN pass (sb3-contrib's loop): reset the state wherever an episode starts.

        :param features: ``(n_seq * T, features_dim)``, sequence-major.
        :param lstm_states: ``(h, c)``, each ``(n_layers, n_seq, hidden)``.
        :param episode_starts: ``(n_seq * T,)``.
        :param lstm: the actor's or the critic's RNN.
        :return: RNN outputs ``(n_seq * T, hidden)`` and the final ``(h, c)``.
        """
        n_seq = lstm_states[0].shape[1]
        inputs = features.reshape((n_seq, -1, lstm.input_size)).swapaxes(0, 1)
        starts = episode_starts.reshape((n_seq, -1)).swapaxes(0, 1)
        states = lstm_states
        outputs = []
        for x_t, start_t in zip(inputs, starts, strict=True):
            keep = (1.0 - start_t).view(1, n_seq, 1)
            out, states = self._rnn_step(lstm, x_t.unsqueeze(0), (keep * states[0], keep * states[1]))
            outputs.append(out)
        return th.flatten(th.cat(outputs).transpose(0, 1), start_dim=0, end_dim=1), states
