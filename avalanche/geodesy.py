"""Local NED metres <-> latitude/longitude/altitude around a home point.

ArduPilot's flat-earth convention (``Location::get_distance_NE``): latitude and longitude
scale linearly with a spherical radius and the cosine of the latitude, altitude is separate.
Over a few kilometres this differs from an exact ellipsoidal conversion by centimetres, and
using the autopilot's own convention keeps the companion's map consistent with the vehicle's.
"""

import math
from dataclasses import dataclass

# ArduPilot's LOCATION_SCALING_FACTOR: metres per degree of latitude (radius 6378100 m).
METRES_PER_DEG = 6378100.0 * math.pi / 180.0


@dataclass(frozen=True)
class Geodetic:
    """A point on the Earth: WGS84 latitude/longitude in degrees, altitude AMSL in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def _lon_scale(lat_deg: float) -> float:
    return max(math.cos(math.radians(lat_deg)), 0.01)


def ned_from_geodetic(origin: Geodetic, point: Geodetic) -> tuple[float, float, float]:
    """North, east, down metres of ``point`` from ``origin``."""
    north = (point.lat_deg - origin.lat_deg) * METRES_PER_DEG
    east = (point.lon_deg - origin.lon_deg) * METRES_PER_DEG * _lon_scale(origin.lat_deg)
    return north, east, origin.alt_m - point.alt_m


def geodetic_from_ned(origin: Geodetic, north_m: float, east_m: float, down_m: float) -> Geodetic:
    """The point ``north_m, east_m, down_m`` from ``origin``."""
    lat = origin.lat_deg + north_m / METRES_PER_DEG
    lon = origin.lon_deg + east_m / (METRES_PER_DEG * _lon_scale(origin.lat_deg))
    return Geodetic(lat, lon, origin.alt_m - down_m)
