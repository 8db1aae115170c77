"""Occupancy matrix T (rock / mine layers), swept area, and their codecs.

Pure core: :mod:`gcs.mapping.grid`, :mod:`gcs.mapping.occupancy`,
:mod:`gcs.mapping.render`.  File I/O only in :mod:`gcs.mapping.store`.
Must not import ``sim``.
"""

from gcs.mapping.grid import GridSpec
from gcs.mapping.occupancy import CellChanges, MapParams, OccupancyMap

__all__ = ["GridSpec", "MapParams", "OccupancyMap", "CellChanges"]
