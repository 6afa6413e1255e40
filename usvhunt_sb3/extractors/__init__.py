"""Features extractors for contract Dict observations (see :mod:`usvhunt_sb3.contract`).

- :class:`FEBExtractor`: the paper's feature embedding block (masked set pooling);
- :class:`RelationalFEBExtractor`: an extension, the FEB with friend-evader relation columns;
- :class:`HistogramExtractor`, :class:`MinimapExtractor`: baseline encoders of the same observation
  (range-azimuth histogram, egocentric image).
"""

from .feb import FEBExtractor
from .histogram import HistogramExtractor, SetGeometry
from .minimap import MinimapExtractor
from .relational import RelationalFEBExtractor

__all__ = ["FEBExtractor", "HistogramExtractor", "MinimapExtractor", "RelationalFEBExtractor", "SetGeometry"]
