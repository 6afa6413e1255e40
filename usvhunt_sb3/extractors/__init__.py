"""Features extractors for contract Dict observations (see :mod:`usvhunt_sb3.contract`)."""

from .feb import FEBExtractor

__all__ = ["FEBExtractor"]
