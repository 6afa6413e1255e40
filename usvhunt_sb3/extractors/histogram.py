"""Range-azimuth histogram encoder: a baseline replacement for the FEB (Xia et al., 2023).

The baseline encodes the *same* contract observation (see :mod:`usvhunt_sb3.contract`) as the FEB, but
instead of pooling per-row embeddings it first rasterises the local sets onto a fixed polar grid
centred on the observing USV, then encodes the grid with a small network. Everything happens inside
the features extractor; the environment is unchanged.

Shared machinery (also used by :class:`~usvhunt_sb3.extractors.minimap.MinimapExtractor`) lives in
:class:`SetGridExtractor`:

- every kept *local* set (not :func:`~usvhunt_sb3.contract.is_critic_key`) is one count channel;
  a row contributes 1 to the cell that holds it when its mask is > 0.5 and its position is finite,
  so padding rows never matter, whatever they hold;
- a row's position in metres is ``(row[x_column], row[y_column]) * scale`` (:class:`SetGeometry`);
  the defaults fit :class:`~usvhunt_sb3.envs.usv_hunt.USVHuntEnv` (``friends``: columns 1, 2 scaled by
  ``d_comm``; ``evaders``: columns 1, 2 scaled by ``d_obs``), i.e. the entity's position relative to
  the USV in world-aligned axes (x east, y north);
- optional extra channels hold the per-cell mean of chosen feature columns (e.g. the evaders'
  demand kappa, column :data:`HUNT_KAPPA_COLUMN`), 0 in empty cells;
- flat local keys are passed through; critic keys (``global_*``) are not spatial images, so when they
  are kept (``exclude_critic_keys=False``, the critic's copy) they are embedded by an internal
  :class:`~usvhunt_sb3.extractors.feb.FEBExtractor` restricted to them.

Rasterising is vectorised (one ``scatter_add`` per set) and no weight depends on a set's capacity
``K``, so a model built for one ``K`` accepts inputs with any other ``K``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import gymnasium
import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from usvhunt_sb3.config import HuntConfig
from usvhunt_sb3.contract import CRITIC_KEY_PREFIX, MASK_SUFFIX, is_critic_key, select_keys
from usvhunt_sb3.extractors.feb import MASK_THRESHOLD, FEBExtractor

__all__ = [
    "HUNT_KAPPA_COLUMN",
    "HUNT_SET_GEOMETRY",
    "HistogramExtractor",
    "SetGeometry",
    "SetGridExtractor",
    "hunt_set_geometry",
]


class SetGeometry(NamedTuple):
    """Where a set row keeps its position and how to convert it to metres.

    :param x_column: feature column of the x (east) coordinate relative to the observing agent.
    :param y_column: feature column of the y (north) coordinate relative to the observing agent.
    :param scale: metres per observation unit (the env divides positions by this range).
    """

    x_column: int
    y_column: int
    scale: float


def hunt_set_geometry(config: HuntConfig) -> dict[str, SetGeometry]:
    """The geometry of a hunting world's local sets: rows ``[d, x, y, ...] / range`` with its ranges.

    :param config: the world (its ``d_comm`` and ``d_obs`` scale the rows).
    :return: ``{"friends", "evaders", "evader_memory"}`` entries (the memory's also without the memory).
    """
    return {
        "friends": SetGeometry(1, 2, float(config.d_comm)),
        "evaders": SetGeometry(1, 2, float(config.d_obs)),
        "evader_memory": SetGeometry(1, 2, float(config.d_comm)),  # with HuntConfig.evader_memory
    }


_HUNT = HuntConfig()
#: Default geometry of the hunting env's local sets (the default ranges; :func:`hunt_set_geometry`
#: for another world's, which :func:`usvhunt_sb3.train.train` passes to grid encoders itself).
HUNT_SET_GEOMETRY: dict[str, SetGeometry] = hunt_set_geometry(_HUNT)
#: Column of the demand kappa in the hunting env's ``evaders`` rows (for ``cell_mean_columns``).
HUNT_KAPPA_COLUMN = 8


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    if not (math.isfinite(float(value)) and float(value) > 0.0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _check_channels(name: str, channels: Sequence[int]) -> list[int]:
    if isinstance(channels, (str, bytes)) or not isinstance(channels, Sequence):
        raise ValueError(f"{name} must be a sequence of integers >= 1, got {channels!r}")
    return [_check_int(f"{name}[{i}]", c, 1) for i, c in enumerate(channels)]


class SetGridExtractor(BaseFeaturesExtractor):
    """Base class: rasterise the local sets of a contract observation onto a grid, encode it, add flat keys.

    Subclasses define the grid by :attr:`grid_shape` and :meth:`_cell_index`, build ``self.encoder``
    (``(B, C, *grid_shape) -> (B, grid_features_dim)``) after calling this ``__init__``, and name the
    grid part with ``grid_name``.

    Output layout: ``[grid encoding, flat local keys sorted by name, global embedding]``; the slice of
    each part is in :attr:`layout` (``layout[grid_name]``, ``layout["self"]``, ``layout["global"]``).
    Channel order of the grid: one count channel per kept local set (sorted by name), then the mean
    channels in the order given; names in :attr:`channels`.

    :param observation_space: a ``gymnasium.spaces.Dict`` following :mod:`usvhunt_sb3.contract`.
    :param grid_shape: spatial shape of the grid, e.g. ``(n_range, n_azimuth)``.
    :param grid_features_dim: width of the grid encoding.
    :param grid_name: layout name of the grid encoding.
    :param sets: geometry per set name (:class:`SetGeometry` or a ``(x_column, y_column, scale)``
        tuple); merged over :data:`HUNT_SET_GEOMETRY` (entries override or add to the defaults).
    :param cell_mean_columns: ``{set: [column, ...]}``: add one channel per column with the mean of that
        feature over the rows in each cell (0 where empty), e.g. ``{"evaders": [HUNT_KAPPA_COLUMN]}``.
    :param exclude_keys: set or flat keys to ignore (a set's mask goes with it).
    :param exclude_critic_keys: ignore every ``global_*`` key (the actor's copy).
    :param global_extractor_kwargs: keyword arguments of the internal
        :class:`~usvhunt_sb3.extractors.feb.FEBExtractor` that embeds kept critic keys.
    :raises TypeError: if ``observation_space`` is not a Dict space.
    :raises ValueError: on invalid arguments, a local set without geometry, or no local set left.
    """

    grid_shape: tuple[int, ...]

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        grid_shape: tuple[int, ...],
        grid_features_dim: int,
        grid_name: str,
        sets: Mapping[str, SetGeometry | Sequence[float]] | None = None,
        cell_mean_columns: Mapping[str, Sequence[int]] | None = None,
        exclude_keys: Sequence[str] = (),
        exclude_critic_keys: bool = False,
        global_extractor_kwargs: dict[str, Any] | None = None,
    ) -> None:
        name = type(self).__name__
        if not isinstance(observation_space, gymnasium.spaces.Dict):
            raise TypeError(
                f"{name} needs a gymnasium.spaces.Dict observation space following usvhunt_sb3.contract "
                f"(sets NAME + NAME{MASK_SUFFIX}, flat Box keys), got {type(observation_space).__name__}"
            )
        grid_features_dim = _check_int("grid features dim", grid_features_dim, 1)
        kept, set_keys, flat_keys = select_keys(observation_space, exclude_keys, exclude_critic_keys)
        local_sets = [k for k in kept if k in set_keys and not is_critic_key(k)]
        local_flat = [k for k in kept if k in flat_keys and not is_critic_key(k)]
        critic_keys = [k for k in kept if is_critic_key(k)]
        if not local_sets:
            raise ValueError(
                f"{name} needs at least one local (non-{CRITIC_KEY_PREFIX}) set to rasterise; kept keys: {kept}, "
                f"local sets in the space: {[k for k in set_keys if not is_critic_key(k)]}"
            )

        geometry = self._resolve_geometry(observation_space, sets, set_keys, local_sets)
        mean_columns = self._resolve_mean_columns(observation_space, cell_mean_columns, set_keys, local_sets)

        # Critic keys are not spatial: a masked FEB restricted to them keeps the critic's copy
        # capacity-independent and permutation-invariant like the grid part.
        global_extractor = None
        sub: dict[str, gymnasium.spaces.Space] = {}
        for key in critic_keys:
            sub[key] = observation_space.spaces[key]
            if key in set_keys:
                sub[key + MASK_SUFFIX] = observation_space.spaces[key + MASK_SUFFIX]
        if sub:
            global_extractor = FEBExtractor(gymnasium.spaces.Dict(sub), **(global_extractor_kwargs or {}))

        layout: dict[str, slice] = {grid_name: slice(0, grid_features_dim)}
        offset = grid_features_dim
        for key in local_flat:
            size = int(np.prod(observation_space.spaces[key].shape))
            layout[key] = slice(offset, offset + size)
            offset += size
        if global_extractor is not None:
            layout["global"] = slice(offset, offset + global_extractor.features_dim)
            offset += global_extractor.features_dim

        super().__init__(observation_space, features_dim=offset)
        self.grid_shape = tuple(int(s) for s in grid_shape)
        self.grid_features_dim = grid_features_dim
        self.grid_name = grid_name
        self.layout = layout
        self.set_keys = local_sets
        self.flat_keys = local_flat
        self.critic_keys = critic_keys
        self.geometry = geometry
        self.mean_columns = mean_columns
        self.channels = list(local_sets) + [f"{key}.mean[{col}]" for key, col in mean_columns]
        self.global_extractor = global_extractor
        self._global_obs_keys = list(sub)
        self.encoder: nn.Module = nn.Identity()  # set by the subclass

    @property
    def n_channels(self) -> int:
        """Number of grid channels (count channels + mean channels)."""
        return len(self.channels)

    @staticmethod
    def _resolve_geometry(
        space: gymnasium.spaces.Dict,
        sets: Mapping[str, SetGeometry | Sequence[float]] | None,
        set_keys: list[str],
        local_sets: list[str],
    ) -> dict[str, SetGeometry]:
        sets = dict(sets or {})
        unknown = sorted(set(sets) - set(set_keys))
        if unknown:
            raise ValueError(
                f"sets has entries for unknown set keys {unknown}; set keys in the space: {sorted(set_keys)}"
            )
        merged: dict[str, Any] = {**HUNT_SET_GEOMETRY, **sets}
        geometry: dict[str, SetGeometry] = {}
        for key in local_sets:
            if key not in merged:
                raise ValueError(
                    f"set {key!r} has no position columns: pass sets={{{key!r}: SetGeometry(x_column=..., "
                    f"y_column=..., scale=...)}} or exclude_keys=[{key!r}]"
                )
            entry = merged[key]
            try:
                x_col, y_col, scale = entry
            except (TypeError, ValueError):
                raise ValueError(
                    f"sets[{key!r}] must be a SetGeometry or (x_column, y_column, scale), got {entry!r}"
                ) from None
            n_feat = int(space.spaces[key].shape[1])
            origin = "" if key in sets else " (the hunting-env default; pass sets=... for another layout)"
            for field, col in (("x_column", x_col), ("y_column", y_col)):
                if isinstance(col, bool) or not isinstance(col, (int, np.integer)) or not 0 <= col < n_feat:
                    raise ValueError(
                        f"sets[{key!r}].{field} must be an integer in [0, {n_feat - 1}] "
                        f"(set {key!r} has F={n_feat} columns), got {col!r}{origin}"
                    )
            if x_col == y_col:
                raise ValueError(f"sets[{key!r}]: x_column and y_column must differ, both are {x_col}")
            geometry[key] = SetGeometry(int(x_col), int(y_col), _check_positive(f"sets[{key!r}].scale", scale))
        return geometry

    @staticmethod
    def _resolve_mean_columns(
        space: gymnasium.spaces.Dict,
        cell_mean_columns: Mapping[str, Sequence[int]] | None,
        set_keys: list[str],
        local_sets: list[str],
    ) -> list[tuple[str, int]]:
        out: list[tuple[str, int]] = []
        for key, cols in (cell_mean_columns or {}).items():
            if key not in local_sets:
                raise ValueError(
                    f"cell_mean_columns names {key!r}, which is not a kept local set; kept local sets: {local_sets}"
                )
            if isinstance(cols, (int, np.integer)):
                cols = [cols]
            n_feat = int(space.spaces[key].shape[1])
            for col in cols:
                if isinstance(col, bool) or not isinstance(col, (int, np.integer)) or not 0 <= col < n_feat:
                    raise ValueError(
                        f"cell_mean_columns[{key!r}] entries must be integers in [0, {n_feat - 1}], got {col!r}"
                    )
                out.append((key, int(col)))
        return out

    def _cell_index(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat cell index of positions in metres (row-major over :attr:`grid_shape`).

        :param x: x (east) in metres, shape ``(B, K)``; finite.
        :param y: y (north) in metres, shape ``(B, K)``; finite.
        :return: ``(index, inside)``: a long index (any value where not inside) and a boolean mask of
            the positions that fall on the grid.
        """
        raise NotImplementedError

    def grid(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Rasterise the local sets.

        :param observations: batched tensors; sets may use any capacity ``K``.
        :return: shape ``(B, n_channels, *grid_shape)``; count channels hold the number of valid rows
            per cell, mean channels the per-cell mean of their column (0 in empty cells).
        """
        n_cells = int(np.prod(self.grid_shape))
        counts: dict[str, torch.Tensor] = {}
        cells: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        for key in self.set_keys:
            items = observations[key]
            geo = self.geometry[key]
            dtype = items.dtype if items.dtype.is_floating_point else torch.float32
            items = items.to(dtype)
            x = items[..., geo.x_column] * geo.scale
            y = items[..., geo.y_column] * geo.scale
            ok = (observations[key + MASK_SUFFIX] > MASK_THRESHOLD) & torch.isfinite(x) & torch.isfinite(y)
            zero = torch.zeros((), dtype=dtype, device=items.device)
            # torch.where, not multiplication: NaN/inf garbage in padding rows must not leak.
            x, y = torch.where(ok, x, zero), torch.where(ok, y, zero)
            index, inside = self._cell_index(x, y)
            ok = ok & inside
            index = torch.where(ok, index, torch.zeros_like(index))
            weight = ok.to(dtype)
            counts[key] = torch.zeros(items.shape[0], n_cells, dtype=dtype, device=items.device).scatter_add_(
                1, index, weight
            )
            cells[key] = (index, weight)
        planes = [counts[key] for key in self.set_keys]
        for key, col in self.mean_columns:
            index, weight = cells[key]
            values = observations[key][..., col].to(weight.dtype)
            values = torch.where(weight > 0, values, torch.zeros_like(values))
            total = torch.zeros_like(counts[key]).scatter_add_(1, index, values)
            planes.append(total / counts[key].clamp(min=1.0))
        return torch.stack(planes, dim=1).reshape(-1, len(planes), *self.grid_shape)

    def encode_grid(self, grid: torch.Tensor) -> torch.Tensor:
        """Encode a grid batch ``(B, n_channels, *grid_shape)`` into ``(B, grid_features_dim)``.

        Subclasses may override it to choose the memory layout; the default applies ``self.encoder``.

        :param grid: grids as :meth:`grid` returns them.
        :return: the grid encoding.
        """
        return self.encoder(grid)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Extract features.

        :param observations: batched tensors; sets may use any capacity ``K``; unused keys are ignored.
        :return: features of shape ``(B, features_dim)``.
        """
        grid = self.grid(observations)
        param = next(self.encoder.parameters(), None)
        if param is not None:
            grid = grid.to(param.dtype)
        pieces = [self.encode_grid(grid)]
        pieces += [observations[key].flatten(start_dim=1).to(pieces[0].dtype) for key in self.flat_keys]
        if self.global_extractor is not None:
            pieces.append(self.global_extractor({k: observations[k] for k in self._global_obs_keys}))
        return torch.cat(pieces, dim=1)


class _AzimuthCircularConv(nn.Module):
    """3x3 convolution over a (range, azimuth) grid: circular padding in azimuth, zero padding in range."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size=3, stride=stride, padding=(1, 0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Azimuth wraps around (bin A-1 neighbours bin 0); range does not.
        return self.conv(F.pad(x, (1, 1, 0, 0), mode="circular"))


class HistogramExtractor(SetGridExtractor):
    """Range-azimuth histogram of the local sets, a small CNN, plus the flat keys.

    Grid ``(B, C, n_range, n_azimuth)`` centred on the observing USV, with ``r = hypot(x, y)`` and
    ``theta = atan2(y, x)`` in world-aligned axes (x east, y north, theta counter-clockwise from +x):

    - range bin ``i = floor(r / range_cell)``, covering ``[i, i + 1) * range_cell``; rows with
      ``r >= n_range * range_cell`` are dropped (default) or, with ``clamp_range=True``, counted in the
      last bin;
    - azimuth bin ``j = floor(theta / w + 1/2) mod n_azimuth`` with ``w = 2 pi / n_azimuth``: bin ``j`` is
      *centred* on ``theta = j w``, so bin 0 holds directions around +x (east) and the cardinal
      directions never fall on a bin edge (bin 0 covers ``[-w/2, w/2)``).

    Encoder: ``conv_channels`` 3x3 convolutions (circular padding in azimuth, zero padding in range;
    stride 1 for the first, 2 for the others), each followed by ``activation_fn``, then flatten ->
    ``Linear(., features_dim_hist)`` -> ``activation_fn``. ``conv_channels=()`` gives the plain
    flatten -> Linear -> activation baseline.

    ``features_dim = features_dim_hist + sum of flat local sizes (+ the global FEB's features_dim when
    critic keys are kept)``; with the hunting env's actor keys: ``128 + 2 + 4 = 134``.

    :param observation_space: a ``gymnasium.spaces.Dict`` following :mod:`usvhunt_sb3.contract`.
    :param n_range: number of range bins (>= 1); the paper: 20.
    :param n_azimuth: number of azimuth bins (>= 1); 24 bins of 15 degrees by default.
    :param range_cell: radial size of a range bin in metres (> 0); 20 m x 20 bins = 400 m (d_obs).
    :param clamp_range: count rows beyond the last bin in the last bin instead of dropping them.
    :param features_dim_hist: width of the histogram encoding (>= 1).
    :param conv_channels: output channels of the convolutions (each >= 1); may be empty.
    :param activation_fn: activation class of the encoder.
    :param sets: geometry per set (see :class:`SetGridExtractor`); defaults fit the hunting env.
    :param cell_mean_columns: extra per-cell mean channels, e.g. ``{"evaders": [HUNT_KAPPA_COLUMN]}``.
    :param exclude_keys: set or flat keys to ignore (a set's mask goes with it).
    :param exclude_critic_keys: ignore every ``global_*`` key (the actor's copy).
    :param global_extractor_kwargs: keyword arguments of the FEB that embeds kept critic keys.
    :raises TypeError: if ``observation_space`` is not a Dict space.
    :raises ValueError: on invalid arguments (the message names the field and its valid range).
    """

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        n_range: int = 20,
        n_azimuth: int = 24,
        range_cell: float = 20.0,
        clamp_range: bool = False,
        features_dim_hist: int = 128,
        conv_channels: Sequence[int] = (16, 32),
        activation_fn: type[nn.Module] = nn.ReLU,
        sets: Mapping[str, SetGeometry | Sequence[float]] | None = None,
        cell_mean_columns: Mapping[str, Sequence[int]] | None = None,
        exclude_keys: Sequence[str] = (),
        exclude_critic_keys: bool = False,
        global_extractor_kwargs: dict[str, Any] | None = None,
    ) -> None:
        n_range = _check_int("n_range", n_range, 1)
        n_azimuth = _check_int("n_azimuth", n_azimuth, 1)
        range_cell = _check_positive("range_cell", range_cell)
        features_dim_hist = _check_int("features_dim_hist", features_dim_hist, 1)
        channels = _check_channels("conv_channels", conv_channels)
        super().__init__(
            observation_space,
            grid_shape=(n_range, n_azimuth),
            grid_features_dim=features_dim_hist,
            grid_name="histogram",
            sets=sets,
            cell_mean_columns=cell_mean_columns,
            exclude_keys=exclude_keys,
            exclude_critic_keys=exclude_critic_keys,
            global_extractor_kwargs=global_extractor_kwargs,
        )
        self.n_range = n_range
        self.n_azimuth = n_azimuth
        self.range_cell = range_cell
        self.clamp_range = bool(clamp_range)

        layers: list[nn.Module] = []
        in_ch = self.n_channels
        for i, out_ch in enumerate(channels):
            layers += [_AzimuthCircularConv(in_ch, out_ch, stride=1 if i == 0 else 2), activation_fn()]
            in_ch = out_ch
        conv = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n_flat = conv(torch.zeros(1, self.n_channels, n_range, n_azimuth)).shape[1]
        self.encoder = nn.Sequential(conv, nn.Linear(n_flat, features_dim_hist), activation_fn())

    def _cell_index(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        r_bin = torch.floor(torch.hypot(x, y) / self.range_cell)
        if self.clamp_range:
            inside = torch.ones_like(r_bin, dtype=torch.bool)
            r_bin = r_bin.clamp(max=self.n_range - 1)
        else:
            inside = r_bin < self.n_range
            r_bin = torch.where(inside, r_bin, torch.zeros_like(r_bin))  # keep the long cast in range
        width = 2.0 * math.pi / self.n_azimuth
        a_bin = torch.remainder(torch.floor(torch.atan2(y, x) / width + 0.5), self.n_azimuth)
        return (r_bin * self.n_azimuth + a_bin).long(), inside

    def histogram(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """The raw range-azimuth histogram (what the encoder reads).

        :param observations: batched tensors; sets may use any capacity ``K``.
        :return: shape ``(B, n_channels, n_range, n_azimuth)``; channel names in :attr:`channels`.
        """
        return self.grid(observations)
