"""The avalanche as both the rescue team and the simulator describe it.

The search configuration (companion) and the world file (simulator) share one ``area`` block:
a parallelogram of corners and the terrain plane through their altitudes. Both programs parse
it with this package so that they agree on its meaning; neither imports the other.
"""

import logging

from avalanche.area import Parallelogram
from avalanche.areaspec import AreaSpec, parse_area
from avalanche.errors import AvalancheError, ConfigError
from avalanche.geodesy import Geodetic, geodetic_from_ned, ned_from_geodetic
from avalanche.terrain import TerrainPlane

logging.getLogger(__name__).addHandler(logging.NullHandler())

__all__ = [
    "AreaSpec",
    "AvalancheError",
    "ConfigError",
    "Geodetic",
    "Parallelogram",
    "TerrainPlane",
    "geodetic_from_ned",
    "ned_from_geodetic",
    "parse_area",
]
