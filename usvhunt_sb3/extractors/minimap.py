"""Egocentric minimap encoder: a baseline replacement for the FEB (Xia et al., 2023).

The local sets of a contract observation (see :mod:`usvhunt_sb3.contract`) are drawn as count channels
of a square image centred on the observing USV, which a small CNN encodes; flat keys are passed
through and kept critic keys are embedded by an internal FEB. Set geometry, masking, mean channels and
critic-key handling are those of :class:`~usvhunt_sb3.extractors.histogram.SetGridExtractor`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import torch
from torch import nn

from usvhunt_sb3.extractors.histogram import (
    SetGeometry,
    SetGridExtractor,
    _check_channels,
    _check_int,
    _check_positive,
)

__all__ = ["MinimapExtractor"]


class MinimapExtractor(SetGridExtractor):
    """Egocentric ``size x size`` image of the local sets, a small CNN, plus the flat keys.

    Pixel convention (world-aligned, north up, as a map is drawn): with ``c = size // 2`` the USV is
    in pixel ``(row, col) = (c, c)``, and an entity at ``(x, y)`` metres (x east, y north) lands in

    - ``col = c + floor(x / pixel_size + 1/2)`` (columns grow eastwards),
    - ``row = c - floor(y / pixel_size + 1/2)`` (rows grow *southwards*: row 0 is the northern edge),

    so each pixel is centred on a multiple of ``pixel_size``; the map covers
    ``+-(c + 1/2) * pixel_size`` (21 x 40 m: +-420 m) and rows outside it are dropped.
    E.g. with the defaults an evader at ``(+80, -40)`` m is in pixel ``(row, col) = (11, 12)``.

    Encoder: ``conv_channels`` 3x3 convolutions (zero padding 1; stride 1 for the first, 2 for the
    others), each followed by ``activation_fn``, then flatten -> ``Linear(., features_dim_map)`` ->
    ``activation_fn``. Defaults: conv 16 -> conv 32 stride 2 (21 -> 11) -> Linear(3872, 128).

    ``features_dim = features_dim_map + sum of flat local sizes (+ the global FEB's features_dim when
    critic keys are kept)``; with the hunting env's actor keys: ``128 + 2 + 4 = 134``.

    :param observation_space: a ``gymnasium.spaces.Dict`` following :mod:`usvhunt_sb3.contract`.
    :param size: side of the square image in pixels, odd so that the USV is in the centre pixel (>= 1).
    :param pixel_size: side of a pixel in metres (> 0).
    :param features_dim_map: width of the image encoding (>= 1).
    :param conv_channels: output channels of the convolutions (each >= 1); may be empty.
    :param activation_fn: activation class of the encoder.
    :param channels_last: on CPU, feed the CNN its image in NHWC memory order (``torch.channels_last``).
        The result is the same up to float rounding; oneDNN's CPU convolutions run faster on these
        few-channel images in that order (``benchmarks/extractor_throughput.py`` measures it side by
        side). Images on other devices keep the NCHW order (not measured there). False: always NCHW.
    :param sets: geometry per set (see :class:`~usvhunt_sb3.extractors.histogram.SetGridExtractor`);
        defaults fit the hunting env.
    :param cell_mean_columns: extra per-pixel mean channels, e.g. ``{"evaders": [8]}`` (kappa).
    :param exclude_keys: set or flat keys to ignore (a set's mask goes with it).
    :param exclude_critic_keys: ignore every ``global_*`` key (the actor's copy).
    :param global_extractor_kwargs: keyword arguments of the FEB that embeds kept critic keys.
    :raises TypeError: if ``observation_space`` is not a Dict space.
    :raises ValueError: on invalid arguments (the message names the field and its valid range).
    """

    def __init__(
        self,
        observation_space: gymnasium.spaces.Dict,
        size: int = 21,
        pixel_size: float = 40.0,
        features_dim_map: int = 128,
        conv_channels: Sequence[int] = (16, 32),
        activation_fn: type[nn.Module] = nn.ReLU,
        channels_last: bool = True,
        sets: Mapping[str, SetGeometry | Sequence[float]] | None = None,
        cell_mean_columns: Mapping[str, Sequence[int]] | None = None,
        exclude_keys: Sequence[str] = (),
        exclude_critic_keys: bool = False,
        global_extractor_kwargs: dict[str, Any] | None = None,
    ) -> None:
        size = _check_int("size", size, 1)
        if size % 2 == 0:
            raise ValueError(f"size must be an odd integer >= 1 (the USV sits in the centre pixel), got {size}")
        pixel_size = _check_positive("pixel_size", pixel_size)
        features_dim_map = _check_int("features_dim_map", features_dim_map, 1)
        channels = _check_channels("conv_channels", conv_channels)
        if not isinstance(channels_last, bool):
            raise ValueError(f"channels_last must be True or False, got {channels_last!r}")
        super().__init__(
            observation_space,
            grid_shape=(size, size),
            grid_features_dim=features_dim_map,
            grid_name="minimap",
            sets=sets,
            cell_mean_columns=cell_mean_columns,
            exclude_keys=exclude_keys,
            exclude_critic_keys=exclude_critic_keys,
            global_extractor_kwargs=global_extractor_kwargs,
        )
        self.size = size
        self.pixel_size = pixel_size
        self.half_extent = (size // 2 + 0.5) * pixel_size
        # Without convolutions the memory order changes nothing (Flatten gives the NCHW order anyway).
        self.channels_last = channels_last and bool(channels)

        layers: list[nn.Module] = []
        in_ch = self.n_channels
        for i, out_ch in enumerate(channels):
            layers += [nn.Conv2d(in_ch, out_ch, kernel_size=3, stride=1 if i == 0 else 2, padding=1), activation_fn()]
            in_ch = out_ch
        conv = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n_flat = conv(torch.zeros(1, self.n_channels, size, size)).shape[1]
        self.encoder = nn.Sequential(conv, nn.Linear(n_flat, features_dim_map), activation_fn())

    def _cell_index(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.size // 2
        col = c + torch.floor(x / self.pixel_size + 0.5)
        row = c - torch.floor(y / self.pixel_size + 0.5)
        inside = (col >= 0) & (col < self.size) & (row >= 0) & (row < self.size)
        zero = torch.zeros_like(col)
        # Zero outside positions before the long cast so that far-away rows cannot overflow it.
        row, col = torch.where(inside, row, zero), torch.where(inside, col, zero)
        return (row * self.size + col).long(), inside

    def minimap(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """The raw egocentric image (what the CNN reads).

        :param observations: batched tensors; sets may use any capacity ``K``.
        :return: shape ``(B, n_channels, size, size)``, row 0 north, column 0 west; channel names in
            :attr:`channels`.
        """
        return self.grid(observations)

    def encode_grid(self, grid: torch.Tensor) -> torch.Tensor:
        """Encode an image batch ``(B, n_channels, size, size)`` (see :attr:`channels_last`).

        :param grid: images as :meth:`minimap` returns them.
        :return: shape ``(B, features_dim_map)``.
        """
        if self.channels_last and grid.device.type == "cpu":
            grid = grid.contiguous(memory_format=torch.channels_last)
        return self.encoder(grid)
