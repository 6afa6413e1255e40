"""FEB with friend-evader relations: an extension of the paper's feature embedding block.

The FEB embeds the friends and the evaders separately and pools each set on its own, so the policy
cannot tell *which* evader the friends it sees are hunting: max and mean pooling of the two sets
lose the pairing. A hunter's choice of target depends on exactly that (is this evader already
surrounded, am I among its nearest USVs?). :class:`RelationalFEBExtractor` appends to each row of a
*target* set (default ``evaders``) features of its relation to the rows of a *source* set (default
``friends``), computed from the observation alone, so the policy stays decentralised:

- for each radius ``r`` in ``radii`` (metres): the number of valid source rows within ``r`` of the
  target (hunters already around it);
- the number of source rows nearer to the target than the observing USV (0: I am its nearest);
- the distance from the target to its nearest source row, over the target set's scale (2.0 when
  no source row is valid).

Then every set goes through the FEB as usual (the appended columns are standardised like the
others). Positions come from :class:`~usvhunt_sb3.extractors.histogram.SetGeometry` (defaults: the
hunting env's layout and :class:`~usvhunt_sb3.config.HuntConfig`'s default ranges; pass ``sets``
when the world's ``d_obs`` or ``d_comm`` differ). No weight depends on a set's capacity.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
import torch

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.contract import MASK_SUFFIX, select_keys
from usvhunt_sb3.extractors.feb import MASK_THRESHOLD, FEBExtractor
from usvhunt_sb3.extractors.histogram import SetGeometry, SetGridExtractor, _check_positive

__all__ = ["RelationalFEBExtractor", "DEFAULT_RADII"]

_HUNT = HuntConfig()
#: Default radii (m): the capture radius d_cap and 2.5 d_cap (the heuristic's "hunters" radius).
DEFAULT_RADII: tuple[float, ...] = (float(_HUNT.d_cap), 2.5 * float(_HUNT.d_cap))
#: Nearest-source distance reported when no source row is valid (in target-scale units).
NO_SOURCE_DISTANCE = 2.0


class RelationalFEBExtractor(FEBExtractor):
    """:class:`~usvhunt_sb3.extractors.feb.FEBExtractor` whose target rows carry their relation to a source set.

    ``features_dim`` is the FEB's (the appended columns widen the target's rows, not the output).

    :param observation_space: a ``gymnasium.spaces.Dict`` following :mod:`usvhunt_sb3.contract`.
    :param target: the set whose rows get the relation columns.
    :param source: the set they are related to.
    :param radii: radii (m) of the source counts, each > 0 (may be empty).
    :param sets: positions of the two sets, ``{key: SetGeometry or (x_column, y_column, scale)}``
        (default: the hunting env's layout at the default ranges).
    :param exclude_critic_keys: skip the ``global_*`` critic keys (as the FEB's).
    :param feb_kwargs: :class:`~usvhunt_sb3.extractors.feb.FEBExtractor` arguments (``embed_dim``,
        ``dropout``, ``exclude_keys``, ...).
    :raises ValueError: if ``target`` or ``source`` is not a kept set key, or on a bad radius or geometry.
    """

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        target: str = "evaders",
        source: str = "friends",
        radii: Sequence[float] = DEFAULT_RADII,
        sets: Mapping[str, SetGeometry | Sequence[float]] | None = None,
        exclude_critic_keys: bool = False,
        **feb_kwargs: Any,
    ) -> None:
        # Named, not in **feb_kwargs: DPOMHPolicy's encoders pass it only to classes that name it.
        feb_kwargs["exclude_critic_keys"] = exclude_critic_keys
        if not isinstance(observation_space, gymnasium.spaces.Dict):
            raise TypeError(
                f"RelationalFEBExtractor needs a Dict observation space, got {type(observation_space).__name__}"
            )
        kept, all_sets, _ = select_keys(
            observation_space, feb_kwargs.get("exclude_keys", ()), feb_kwargs.get("exclude_critic_keys", False)
        )
        set_keys = [k for k in kept if k in all_sets]
        for name, key in (("target", target), ("source", source)):
            if key not in set_keys:
                raise ValueError(f"{name}={key!r} is not a kept set key; kept set keys: {sorted(set_keys)}")
        if target == source:
            raise ValueError(f"target and source must differ, both are {target!r}")
        self.radii = [_check_positive(f"radii[{i}]", r) for i, r in enumerate(radii)]
        geometry = SetGridExtractor._resolve_geometry(
            observation_space,
            {k: v for k, v in (sets or {}).items() if k in (target, source)},
            set_keys,
            [target, source],
        )
        self.target, self.source = target, source
        self.target_geometry, self.source_geometry = geometry[target], geometry[source]
        self.n_relation_columns = len(self.radii) + 2
        widened = dict(observation_space.spaces)
        k, f = observation_space.spaces[target].shape
        widened[target] = gymnasium.spaces.Box(-np.inf, np.inf, (k, f + self.n_relation_columns), np.float32)
        super().__init__(gymnasium.spaces.Dict(widened), **feb_kwargs)
        # SB3 reads the (unwidened) space of the observations it feeds; keep it.
        self._observation_space = observation_space

    def relations(self, observations: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """The relation columns of every target row.

        :param observations: batched tensors with the target and source sets and masks.
        :return: ``(B, K_target, n_relation_columns)``.
        """
        tg, sg = self.target_geometry, self.source_geometry
        tgt, src = observations[self.target], observations[self.source]
        if src.shape[1] == 0:  # no room for a source row (e.g. a lone USV has no friends)
            lone = torch.zeros(*tgt.shape[:2], self.n_relation_columns, dtype=tgt.dtype, device=tgt.device)
            lone[..., -1] = NO_SOURCE_DISTANCE
            return lone
        t_xy = torch.stack([tgt[..., tg.x_column], tgt[..., tg.y_column]], dim=-1) * tg.scale  # (B, M, 2)
        s_xy = torch.stack([src[..., sg.x_column], src[..., sg.y_column]], dim=-1) * sg.scale  # (B, K, 2)
        valid = (observations[self.source + MASK_SUFFIX] > MASK_THRESHOLD)[:, None, :]  # (B, 1, K)
        dist = torch.linalg.vector_norm(t_xy[:, :, None, :] - s_xy[:, None, :, :], dim=-1)  # (B, M, K)
        own = torch.linalg.vector_norm(t_xy, dim=-1)  # (B, M): the observer is at the origin
        cols = [((dist < r) & valid).sum(dim=-1).to(tgt.dtype) for r in self.radii]
        cols.append(((dist < own[..., None]) & valid).sum(dim=-1).to(tgt.dtype))
        far = torch.full_like(dist, NO_SOURCE_DISTANCE * tg.scale)
        cols.append(
            torch.where(valid, dist, far).min(dim=-1).values.clamp(max=NO_SOURCE_DISTANCE * tg.scale) / tg.scale
        )
        return torch.stack(cols, dim=-1)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Append the relation columns to the target rows, then run the FEB.

        :param observations: batched tensors (any set capacities).
        :return: features of shape ``(B, features_dim)``.
        """
        widened = dict(observations)
        widened[self.target] = torch.cat([observations[self.target], self.relations(observations)], dim=-1)
        return super().forward(widened)
