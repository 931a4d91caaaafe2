"""The ``area`` block both files share, as written, and its meaning once home is known.

The search configuration and the world file describe the avalanche with the same block:
corners in local metres or in latitude/longitude, and optional corner altitudes. The
companion learns its home only from the vehicle, so the block is kept as written
(:class:`AreaSpec`) and resolved into a :class:`~avalanche.area.Parallelogram` and a
:class:`~avalanche.terrain.TerrainPlane` around that home.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass

from avalanche import yamlfile
from avalanche.area import Ne, Parallelogram
from avalanche.errors import ConfigError
from avalanche.geodesy import Geodetic, ned_from_geodetic
from avalanche.terrain import TerrainPlane

# The flat-earth lat/lon conversion (avalanche.geodesy) is centimetre-accurate over a few km.
MAX_LATLON_CORNER_DISTANCE_M = 20_000.0
MAX_CORNER_DISTANCE_M = MAX_LATLON_CORNER_DISTANCE_M
"""Local corners are bounded like lat/lon ones: a corner 1e7 m away is a typing error."""
MAX_AREA_M2 = 10e6
"""10 km²: twenty times a large avalanche's debris, and more than a battery can search. The
plan of a larger area (path, TOPPRA timing) would take minutes, before take-off."""


def _check_size(area: Parallelogram, name: str) -> None:
    if area.area_m2 > MAX_AREA_M2:
        raise ConfigError(
            name,
            f"{area.area_m2 / 1e6:.3g} km² is larger than the {MAX_AREA_M2 / 1e6:.0f} km² "
            "a search can plan",
        )


@dataclass(frozen=True)
class AreaSpec:
    """The ``area`` block as a file gives it, before the home position is known.

    Exactly one of ``corners_ne_m`` (local (north, east) metres from home) and
    ``corners_latlon_deg`` (WGS84 (lat, lon) degrees) is set: four corners in order around a
    parallelogram. ``corner_alt_m``: the corners' altitudes AMSL in metres (the terrain is the
    plane through them), or ``None`` for flat terrain at the home altitude. Build it with
    :func:`parse_area` or directly: it checks itself.
    """

    corners_ne_m: tuple[Ne, Ne, Ne, Ne] | None = None
    corners_latlon_deg: tuple[Ne, Ne, Ne, Ne] | None = None
    corner_alt_m: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        ne, latlon = self.corners_ne_m, self.corners_latlon_deg
        if (ne is None) == (latlon is None):
            raise ConfigError(
                "area",
                "give exactly one of corners_ne_m (metres from home) and corners_latlon_deg"
                + (", not both" if ne is not None else ""),
            )
        if ne is not None:
            # Local corners need no home: check the shape and the terrain now, at the edge.
            area = Parallelogram.from_corners(ne, "area.corners_ne_m")
            for i, (n, e) in enumerate(ne):
                if math.hypot(n, e) > MAX_CORNER_DISTANCE_M:
                    raise ConfigError(
                        f"area.corners_ne_m[{i}]",
                        f"{math.hypot(n, e) / 1000:.1f} km from home: corners must lie within "
                        f"{MAX_CORNER_DISTANCE_M / 1000:.0f} km",
                    )
            _check_size(area, "area.corners_ne_m")
            if self.corner_alt_m is not None:
                TerrainPlane.through_corners(area, self.corner_alt_m, "area.corner_alt_m")
        elif latlon is not None:
            name = "area.corners_latlon_deg"
            if len(latlon) != 4:
                raise ConfigError(name, f"expected 4 corners [[lat, lon], ...], got {len(latlon)}")
            for i, (lat, lon) in enumerate(latlon):
                if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                    raise ConfigError(
                        f"{name}[{i}]", f"latitude/longitude out of range: {lat}, {lon}"
                    )
        if self.corner_alt_m is not None and len(self.corner_alt_m) != 4:
            raise ConfigError(
                "area.corner_alt_m",
                f"expected 4 altitudes, one a corner, got {len(self.corner_alt_m)}",
            )

    def resolve(self, home: Geodetic) -> tuple[Parallelogram, TerrainPlane]:
        """The area and terrain in the local frame of ``home`` (the vehicle's home position).

        Latitude/longitude corners become local (north, east) metres around ``home``; without
        corner altitudes the terrain is flat at ``home.alt_m``.

        Raises:
            ConfigError: the corners are not a parallelogram in the local frame, lie more than
                20 km from home, or their altitudes are not on one plane.
        """
        if self.corners_ne_m is not None:
            area = Parallelogram.from_corners(self.corners_ne_m, "area.corners_ne_m")
        else:
            name = "area.corners_latlon_deg"
            corners = []
            for i, (lat, lon) in enumerate(self.corners_latlon_deg or ()):
                n, e, _ = ned_from_geodetic(home, Geodetic(lat, lon, home.alt_m))
                if math.hypot(n, e) > MAX_LATLON_CORNER_DISTANCE_M:
                    raise ConfigError(
                        f"{name}[{i}]",
                        f"{math.hypot(n, e) / 1000:.1f} km from home: corners must lie within "
                        f"{MAX_LATLON_CORNER_DISTANCE_M / 1000:.0f} km",
                    )
                corners.append((n, e))
            area = Parallelogram.from_corners(corners, name)
            _check_size(area, name)
        if self.corner_alt_m is None:
            return area, TerrainPlane.flat(home.alt_m)
        return area, TerrainPlane.through_corners(area, self.corner_alt_m, "area.corner_alt_m")


def parse_area(value: object) -> AreaSpec:
    """The ``area`` block of a search or world file (already loaded from YAML)."""
    if value is None:
        raise ConfigError("area", "missing: give corners_ne_m or corners_latlon_deg")
    area = yamlfile.mapping(value, "area", ("corners_ne_m", "corners_latlon_deg", "corner_alt_m"))

    def corners(key: str, what: str) -> tuple[Ne, Ne, Ne, Ne] | None:
        raw = area.get(key)
        if raw is None:
            return None
        name = f"area.{key}"
        if not isinstance(raw, Sequence) or isinstance(raw, str) or len(raw) != 4:
            got = len(raw) if isinstance(raw, Sequence) else type(raw).__name__
            raise ConfigError(name, f"expected 4 corners [[{what}], ...], got {got}")
        out = [yamlfile.numbers(c, f"{name}[{i}]", f"[{what}]", 2) for i, c in enumerate(raw)]
        return (
            (out[0][0], out[0][1]),
            (out[1][0], out[1][1]),
            (out[2][0], out[2][1]),
            (out[3][0], out[3][1]),
        )

    alts = area.get("corner_alt_m")
    corner_alt = None
    if alts is not None:
        a = yamlfile.numbers(alts, "area.corner_alt_m", "4 altitudes in metres")
        if len(a) != 4:
            raise ConfigError(
                "area.corner_alt_m", f"expected 4 altitudes, one a corner, got {len(a)}"
            )
        corner_alt = (a[0], a[1], a[2], a[3])
    return AreaSpec(
        corners("corners_ne_m", "north, east"),
        corners("corners_latlon_deg", "lat, lon"),
        corner_alt,
    )
