"""The geofence: maximum altitude, a circle around home and an inclusion polygon."""

import math
from collections.abc import Sequence
from dataclasses import dataclass

ALT_MAX_BIT = 1
CIRCLE_BIT = 2
POLYGON_BIT = 4


@dataclass(frozen=True)
class FenceLimits:
    """FENCE_* parameters in SI: which fences, altitude above home, radius, polygon (NE m)."""

    types: int
    alt_max_m: float
    radius_m: float
    polygon_ne_m: tuple[tuple[float, float], ...] = ()


def inside_polygon(north_m: float, east_m: float, poly: Sequence[tuple[float, float]]) -> bool:
    """Even-odd rule point-in-polygon."""
    inside = False
    n = len(poly)
    for i in range(n):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
        if (y1 > east_m) != (y2 > east_m):
            x = x1 + (east_m - y1) * (x2 - x1) / (y2 - y1)
            if north_m < x:
                inside = not inside
    return inside


def breach(
    limits: FenceLimits,
    pos_ned_m: tuple[float, float, float],
    home_ned_m: tuple[float, float, float],
) -> str | None:
    """The name of the fence the vehicle is outside of, or None."""
    n, e, d = pos_ned_m
    if limits.types & ALT_MAX_BIT and home_ned_m[2] - d > limits.alt_max_m:
        return "altitude"
    if (
        limits.types & CIRCLE_BIT
        and math.hypot(n - home_ned_m[0], e - home_ned_m[1]) > limits.radius_m
    ):
        return "circle"
    if (
        limits.types & POLYGON_BIT
        and len(limits.polygon_ne_m) >= 3
        and not inside_polygon(n, e, limits.polygon_ne_m)
    ):
        return "polygon"
    return None
