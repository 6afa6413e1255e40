"""Feature embedding block (FEB) of DPOMH-PPO (Xia et al., 2023) as an SB3 features extractor.

The extractor reads a Dict observation that follows :mod:`usvhunt_sb3.contract`:

- a *set* is a key ``NAME`` holding a ``Box(K, F)`` of items plus ``NAME_mask``, a ``Box(K,)`` in
  [0, 1]; a row is valid when its mask is > 0.5, otherwise it is padding and never influences the
  output, whatever values it holds;
- any other key is a *flat* ``Box`` that is flattened and passed through unchanged.

Each set is embedded permutation-invariantly: masked running standardisation of every feature
column, a shared per-row ``Linear(F, embed_dim)`` + activation, dropout, then masked column-wise max
(CMP) and average (CAP) pooling over the rows. No learned weight or buffer depends on the capacity
``K``, so a model built for one ``K`` accepts inputs with any other ``K``.

Max and average pooling cannot tell how many rows a set holds (a set and the same set twice pool
alike), so a policy with them alone cannot see how many friends it has in view. ``use_count`` (an
extension, off by default) appends each set's number of valid rows divided by ``count_scale``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import gymnasium
import numpy as np
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from usvhunt_sb3.contract import MASK_SUFFIX, select_keys

__all__ = ["FEBExtractor", "MaskedRunningStandardizer", "SetEmbedding"]

# Threshold above which a mask value marks a valid row (masks are nominally 0/1).
MASK_THRESHOLD = 0.5


class MaskedRunningStandardizer(nn.Module):
    """Per-column standardisation with running statistics computed from valid rows only.

    Like SB3's ``RunningMeanStd`` (not a BatchNorm using batch statistics): in training mode the
    running mean/variance are first updated with the valid rows of the batch, then every mode
    standardises with the running statistics. Using the running statistics in both modes keeps the
    policy that is optimised close to the one that collected the rollout (PPO ratios stay meaningful).

    :param num_features: number of feature columns ``F``; the buffers have shape ``(F,)``.
    :param eps: added to the variance before the square root.
    :param clip: standardised values are clipped to ``[-clip, clip]`` so that a column that was
        (near) constant so far cannot blow up when it starts to vary.
    """

    def __init__(self, num_features: int, eps: float = 1e-5, clip: float = 10.0) -> None:
        super().__init__()
        self.eps = eps
        self.clip = clip
        self.register_buffer("running_mean", torch.zeros(num_features))
        self.register_buffer("running_var", torch.ones(num_features))
        self.register_buffer("count", torch.zeros(()))

    def reset_running_stats(self) -> None:
        """Forget the statistics (back to mean 0, variance 1, count 0)."""
        self.running_mean.zero_()
        self.running_var.fill_(1.0)
        self.count.zero_()

    @torch.no_grad()
    def update(self, x: torch.Tensor, valid: torch.Tensor) -> None:
        """Fold the valid rows of a batch into the running statistics (parallel algorithm of Chan et al.).

        Branch-free so that it never forces a device synchronisation; a batch without valid rows
        leaves the statistics unchanged.

        :param x: items, shape ``(B, K, F)``; padding rows must already be zeroed.
        :param valid: boolean validity, shape ``(B, K)``.
        """
        w = valid.to(x.dtype).unsqueeze(-1)
        n = w.sum()
        n_safe = n.clamp(min=1.0)
        batch_mean = (x * w).sum(dim=(0, 1)) / n_safe
        batch_var = (((x - batch_mean) ** 2) * w).sum(dim=(0, 1)) / n_safe
        total = self.count + n
        total_safe = total.clamp(min=1.0)
        delta = batch_mean - self.running_mean
        new_mean = self.running_mean + delta * (n / total_safe)
        m2 = self.running_var * self.count + batch_var * n + delta**2 * (self.count * n / total_safe)
        has_data = total > 0
        self.running_mean.copy_(torch.where(has_data, new_mean, self.running_mean))
        self.running_var.copy_(torch.where(has_data, m2 / total_safe, self.running_var))
        self.count.copy_(total)

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Standardise ``x`` (updating the statistics first in training mode).

        :param x: items, shape ``(B, K, F)``; padding rows must already be zeroed.
        :param valid: boolean validity, shape ``(B, K)``.
        :return: standardised items, same shape (padding rows are not meaningful).
        """
        if self.training:
            self.update(x, valid)
        out = (x - self.running_mean) / torch.sqrt(self.running_var + self.eps)
        return out.clamp(-self.clip, self.clip)


class SetEmbedding(nn.Module):
    """Permutation-invariant embedding of one masked set: standardise, shared MLP row-wise, pool.

    :param num_features: feature columns ``F`` of each row.
    :param embed_dim: width of the row embedding.
    :param use_max: output the masked column-wise max pooling (CMP).
    :param use_mean: output the masked column-wise average pooling (CAP).
    :param dropout: dropout probability on the row embeddings (train mode only).
    :param standardize: apply :class:`MaskedRunningStandardizer` first.
    :param activation_fn: activation class applied after the linear layer.
    :param use_count: also output the number of valid rows divided by ``count_scale`` (one column,
        after the pooling).
    :param count_scale: divisor of the row count (> 0).
    """

    def __init__(
        self,
        num_features: int,
        embed_dim: int,
        use_max: bool = True,
        use_mean: bool = True,
        dropout: float = 0.0,
        standardize: bool = True,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_count: bool = False,
        count_scale: float = 10.0,
    ) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.use_max = use_max
        self.use_mean = use_mean
        self.use_count = bool(use_count)
        self.count_scale = float(count_scale)
        self.norm = MaskedRunningStandardizer(num_features) if standardize else None
        self.linear = nn.Linear(num_features, embed_dim)
        self.activation = activation_fn()
        self.dropout = nn.Dropout(dropout)

    @property
    def output_dim(self) -> int:
        """Width of the pooled output."""
        return self.embed_dim * (int(self.use_max) + int(self.use_mean)) + int(self.use_count)

    def forward(self, items: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Embed and pool a batch of sets.

        :param items: shape ``(B, K, F)``; any ``K`` (including 0) is accepted.
        :param mask: shape ``(B, K)``; values > 0.5 mark valid rows.
        :return: shape ``(B, output_dim)``: ``[max, mean, count]`` (the enabled ones, in that order).
        """
        x = items.to(self.linear.weight.dtype)
        valid = mask > MASK_THRESHOLD
        # torch.where rather than multiplication so that NaN/inf garbage in padding cannot leak.
        x = torch.where(valid.unsqueeze(-1), x, torch.zeros((), dtype=x.dtype, device=x.device))
        if self.norm is not None:
            x = self.norm(x, valid)
        emb = self.dropout(self.activation(self.linear(x)))  # (B, K, D), same weights for every row
        valid3 = valid.unsqueeze(-1)
        any_valid = valid3.any(dim=1)  # (B, 1)
        zero = torch.zeros((), dtype=emb.dtype, device=emb.device)
        pooled = []
        if self.use_max:
            if emb.shape[1] == 0:  # amax cannot reduce an empty dimension
                pooled.append(emb.new_zeros(emb.shape[0], self.embed_dim))
            else:
                neg_inf = torch.full((), float("-inf"), dtype=emb.dtype, device=emb.device)
                col_max = torch.where(valid3, emb, neg_inf).amax(dim=1)
                pooled.append(torch.where(any_valid, col_max, zero))  # empty set -> zeros, not -inf
        if self.use_mean:
            count = valid3.sum(dim=1).clamp(min=1).to(emb.dtype)
            pooled.append(torch.where(valid3, emb, zero).sum(dim=1) / count)
        if self.use_count:
            pooled.append(valid.sum(dim=1, keepdim=True).to(emb.dtype) / self.count_scale)
        return torch.cat(pooled, dim=1)


class FEBExtractor(BaseFeaturesExtractor):
    """Feature embedding block: embeds every set of a contract Dict observation and passes flat keys.

    Output layout: keys sorted by name (sets and flat keys interleaved, masks omitted); a set
    contributes ``[max, mean, count]`` (the enabled ones), a flat key its flattened values. The slice
    of each part is in :attr:`layout` (e.g. ``layout["friends.max"]``, ``layout["self"]``,
    ``layout["friends.count"]``).

    ``features_dim = sum over sets of (embed_dim * (use_max + use_mean) + use_count) + sum of flat
    sizes``.

    :param observation_space: a ``gymnasium.spaces.Dict`` following :mod:`usvhunt_sb3.contract`.
    :param embed_dim: width of each set's row embedding (>= 1).
    :param use_max: output masked column-wise max pooling (CMP) per set.
    :param use_mean: output masked column-wise average pooling (CAP) per set.
    :param dropout: dropout probability on row embeddings, in [0, 1); active in train mode only.
    :param standardize: standardise each set's feature columns with masked running statistics.
    :param exclude_keys: set or flat keys to ignore (a set's mask goes with it).
    :param exclude_critic_keys: ignore every key for which :func:`~usvhunt_sb3.contract.is_critic_key`
        holds; this makes the actor blind to the global state.
    :param activation_fn: activation class applied after the per-row linear layer.
    :param use_count: append each set's number of valid rows / ``count_scale`` (an extension: max
        and average pooling cannot count the rows). Off in the paper's FEB.
    :param count_scale: divisor of the row counts, > 0 (10: a 12v6 USV's 11 friends give 1.1).
    :raises TypeError: if ``observation_space`` is not a Dict space.
    :raises ValueError: on invalid arguments, unknown ``exclude_keys`` or nothing left to extract.
    """

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        embed_dim: int = 32,
        use_max: bool = True,
        use_mean: bool = True,
        dropout: float = 0.0,
        standardize: bool = True,
        exclude_keys: Sequence[str] = (),
        exclude_critic_keys: bool = False,
        activation_fn: type[nn.Module] = nn.ReLU,
        use_count: bool = False,
        count_scale: float = 10.0,
    ) -> None:
        if not isinstance(observation_space, gymnasium.spaces.Dict):
            raise TypeError(
                "FEBExtractor needs a gymnasium.spaces.Dict observation space following "
                f"usvhunt_sb3.contract (sets NAME + NAME{MASK_SUFFIX}, flat Box keys), "
                f"got {type(observation_space).__name__}"
            )
        if isinstance(embed_dim, bool) or not isinstance(embed_dim, (int, np.integer)) or embed_dim < 1:
            raise ValueError(f"embed_dim must be an integer >= 1, got {embed_dim!r}")
        if isinstance(dropout, bool) or not isinstance(dropout, (int, float, np.number)) or not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be a number in [0, 1), got {dropout!r}")
        for name, flag in (
            ("use_max", use_max),
            ("use_mean", use_mean),
            ("standardize", standardize),
            ("exclude_critic_keys", exclude_critic_keys),
            ("use_count", use_count),
        ):
            if not isinstance(flag, (bool, np.bool_)):  # a quoted YAML "false" would turn it on
                raise ValueError(f"{name} must be a bool (true or false), got {flag!r}")
        if exclude_keys is None:  # a YAML `exclude_keys:` with no value
            exclude_keys = ()
        if not (use_max or use_mean):
            raise ValueError("at least one of use_max and use_mean must be True")
        if isinstance(count_scale, bool) or not isinstance(count_scale, (int, float, np.number)):
            raise ValueError(f"count_scale must be a number > 0, got {count_scale!r}")
        if not (np.isfinite(count_scale) and count_scale > 0):
            raise ValueError(f"count_scale must be a finite number > 0, got {count_scale!r}")
        keys, set_keys, flat_keys = select_keys(observation_space, exclude_keys, exclude_critic_keys)
        if not keys:
            raise ValueError(
                f"no observation key left after exclusion (available: {sorted(set_keys + flat_keys)}, "
                f"excluded: {sorted(exclude_keys) if not isinstance(exclude_keys, str) else [exclude_keys]}, "
                f"exclude_critic_keys={exclude_critic_keys})"
            )
        for key in keys:  # a set whose mask key is missing or misspelt would be flattened silently
            shape = observation_space.spaces[key].shape
            if key in flat_keys and len(shape) == 2:
                warnings.warn(
                    f"FEBExtractor: key {key!r} is a Box of shape {shape} with no {key + MASK_SUFFIX!r} key, so "
                    f"it is read as a flat vector of {int(np.prod(shape))} values, not as a set of {shape[0]} "
                    f"rows; add a Box({shape[0]},) mask named {key + MASK_SUFFIX!r} to pool it as a set",
                    UserWarning,
                    stacklevel=2,
                )

        layout: dict[str, slice] = {}
        offset = 0
        for key in keys:
            if key in set_keys:
                for part, on in (("max", use_max), ("mean", use_mean)):
                    if on:
                        layout[f"{key}.{part}"] = slice(offset, offset + int(embed_dim))
                        offset += int(embed_dim)
                if use_count:
                    layout[f"{key}.count"] = slice(offset, offset + 1)
                    offset += 1
            else:
                size = int(np.prod(observation_space.spaces[key].shape))
                layout[key] = slice(offset, offset + size)
                offset += size
        if offset < 1:
            raise ValueError(f"the kept keys {keys} have zero total size")

        super().__init__(observation_space, features_dim=offset)
        self.layout = layout
        self.set_keys = [k for k in keys if k in set_keys]
        self.flat_keys = [k for k in keys if k not in set_keys]
        self._keys = keys
        self.embed_dim = int(embed_dim)
        # A ModuleList (aligned with set_keys) rather than a ModuleDict: any key name works, even
        # ones with '.' or clashing with ModuleDict attributes such as "items" or "keys".
        self.set_embeddings = nn.ModuleList(
            [
                SetEmbedding(
                    num_features=int(observation_space.spaces[key].shape[1]),
                    embed_dim=int(embed_dim),
                    use_max=use_max,
                    use_mean=use_mean,
                    dropout=dropout,
                    standardize=standardize,
                    activation_fn=activation_fn,
                    use_count=use_count,
                    count_scale=float(count_scale),
                )
                for key in self.set_keys
            ]
        )
        self._set_index = {key: i for i, key in enumerate(self.set_keys)}

    def set_embedding(self, key: str) -> SetEmbedding:
        """The embedding module of a set.

        :param key: a set key kept by the extractor.
        :return: its :class:`SetEmbedding`.
        """
        return self.set_embeddings[self._set_index[key]]

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Extract features.

        :param observations: batched tensors; a set ``(B, K, F)`` with its mask ``(B, K)`` may use any
            ``K``; keys not used by the extractor are ignored.
        :return: features of shape ``(B, features_dim)``.
        """
        pieces = []
        for key in self._keys:
            if key in self._set_index:
                embed = self.set_embeddings[self._set_index[key]]
                pieces.append(embed(observations[key], observations[key + MASK_SUFFIX]))
            else:
                pieces.append(observations[key].flatten(start_dim=1))
        return torch.cat(pieces, dim=1)
