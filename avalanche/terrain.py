"""The terrain: a plane through the search area's corner altitudes."""

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from avalanche.area import Parallelogram
from avalanche.errors import ConfigError

MAX_SLOPE_DEG = 45.0
COPLANAR_TOLERANCE_M = 1.0


@dataclass(frozen=True)
class TerrainPlane:
    """Terrain altitude AMSL as a plane over local north/east: ``alt = alt0 + gn·n + ge·e``.

    ``alt0_m`` is the plane's altitude at home (n = e = 0); ``grad_n``, ``grad_e`` are its
    slopes in metres of altitude per metre north and east.
    """

    alt0_m: float
    grad_n: float = 0.0
    grad_e: float = 0.0

    @classmethod
    def flat(cls, alt_m: float) -> "TerrainPlane":
        return cls(alt_m)

    @classmethod
    def through_corners(
        cls, area: Parallelogram, corner_alt_m: object, field: str = "area.corner_alt_m"
    ) -> "TerrainPlane":
        """The plane through four corner altitudes (AMSL); they must be coplanar within 1 m."""
        if not isinstance(corner_alt_m, Sequence) or isinstance(corner_alt_m, str):
            raise ConfigError(field, f"expected 4 altitudes in metres, got {corner_alt_m!r}")
        if len(corner_alt_m) != 4:
            raise ConfigError(field, f"expected 4 altitudes, one a corner, got {len(corner_alt_m)}")
        alts = []
        for v in corner_alt_m:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(field, f"expected finite numbers, got {corner_alt_m!r}")
            alts.append(float(v))
        if len(set(alts)) == 1:
            # Equal corners: exactly flat, without the least-squares fit's 1e-13 m round-off.
            return cls.flat(alts[0])
        design = np.array([[1.0, n, e] for n, e in area.corners_ne_m])
        coef, *_ = np.linalg.lstsq(design, np.array(alts), rcond=None)
        residual = float(np.max(np.abs(design @ coef - np.array(alts))))
        if residual > COPLANAR_TOLERANCE_M:
            raise ConfigError(
                field, f"the corners are not on one plane (off by {residual:.2f} m; A + C = B + D)"
            )
        plane = cls(float(coef[0]), float(coef[1]), float(coef[2]))
        if plane.slope_deg > MAX_SLOPE_DEG:
            raise ConfigError(
                field, f"slope {plane.slope_deg:.1f}° is steeper than {MAX_SLOPE_DEG:.0f}°"
            )
        return plane

    @property
    def slope_deg(self) -> float:
        return math.degrees(math.atan(math.hypot(self.grad_n, self.grad_e)))

    def alt_m(self, north_m: float, east_m: float) -> float:
        """Terrain altitude AMSL under a local point."""
        return self.alt0_m + self.grad_n * north_m + self.grad_e * east_m

    def down_m(self, north_m: float, east_m: float, origin_alt_m: float) -> float:
        """The terrain's NED down coordinate under a point, for an origin at ``origin_alt_m``."""
        return origin_alt_m - self.alt_m(north_m, east_m)
