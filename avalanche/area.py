"""The search area: a parallelogram of four corners in local north/east metres."""

import math
from collections.abc import Sequence
from dataclasses import dataclass

from avalanche.errors import ConfigError

Ne = tuple[float, float]


def _as_corner(value: object, field: str) -> Ne:
    if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != 2:
        raise ConfigError(field, f"expected [north, east] in metres, got {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(field, f"expected finite numbers, got {value!r}")
        out.append(float(v))
    return out[0], out[1]


def _cross(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@dataclass(frozen=True)
class Parallelogram:
    """Corners A, B, C, D in order around the perimeter, local (north, east) metres from home.

    Build it with :meth:`from_corners`, which validates; the edges are ``AB`` (= ``DC``) and
    ``AD`` (= ``BC``).
    """

    corners_ne_m: tuple[Ne, Ne, Ne, Ne]

    @classmethod
    def from_corners(cls, corners: object, field: str = "area.corners_ne_m") -> "Parallelogram":
        """Validate four corners: a real, non-degenerate, non-self-crossing parallelogram."""
        if not isinstance(corners, Sequence) or isinstance(corners, str) or len(corners) != 4:
            got = len(corners) if isinstance(corners, Sequence) else type(corners).__name__
            raise ConfigError(field, f"expected 4 corners [[n, e], ...], got {got}")
        a, b, c, d = (_as_corner(v, f"{field}[{i}]") for i, v in enumerate(corners))
        size = max(math.dist(a, c), math.dist(b, d))
        if size < 1.0:
            raise ConfigError(field, "the corners coincide: the area has no extent")
        area = abs(_cross(b[0] - a[0], b[1] - a[1], d[0] - a[0], d[1] - a[1]))
        if area < 1.0:
            raise ConfigError(field, f"the corners are collinear: area {area:.3g} m²")
        tol = 0.5 + 1e-3 * size
        if math.dist((a[0] + c[0], a[1] + c[1]), (b[0] + d[0], b[1] + d[1])) > tol:
            # Listed out of order, four corners of a parallelogram make a crossed quadrilateral.
            for order in ((a, b, d, c), (a, c, b, d)):
                p, q, r, s = order
                if math.dist((p[0] + r[0], p[1] + r[1]), (q[0] + s[0], q[1] + s[1])) <= tol:
                    raise ConfigError(
                        field, "the corners cross each other: list them in order around the area"
                    )
            gap = math.dist((a[0] + c[0], a[1] + c[1]), (b[0] + d[0], b[1] + d[1]))
            raise ConfigError(field, f"not a parallelogram: A + C - B - D is {gap:.2f} m apart")
        return cls((a, b, c, d))

    @property
    def area_m2(self) -> float:
        a, b, _, d = self.corners_ne_m
        return abs(_cross(b[0] - a[0], b[1] - a[1], d[0] - a[0], d[1] - a[1]))

    @property
    def centre_ne_m(self) -> Ne:
        xs = [c[0] for c in self.corners_ne_m]
        ys = [c[1] for c in self.corners_ne_m]
        return sum(xs) / 4.0, sum(ys) / 4.0

    def _uv(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Coordinates of a point in the edge basis: A + u·AB + v·AD."""
        a, b, _, d = self.corners_ne_m
        abx, aby = b[0] - a[0], b[1] - a[1]
        adx, ady = d[0] - a[0], d[1] - a[1]
        det = _cross(abx, aby, adx, ady)
        px, py = north_m - a[0], east_m - a[1]
        return _cross(px, py, adx, ady) / det, _cross(abx, aby, px, py) / det

    def contains(self, north_m: float, east_m: float) -> bool:
        """Whether a point lies inside the area or on its boundary."""
        u, v = self._uv(north_m, east_m)
        eps = 1e-9
        return -eps <= u <= 1 + eps and -eps <= v <= 1 + eps

    def distance_outside_m(self, north_m: float, east_m: float) -> float:
        """Distance from a point to the area: 0 inside, else to the nearest edge."""
        if self.contains(north_m, east_m):
            return 0.0
        return min(
            _segment_distance((north_m, east_m), p, q)
            for p, q in zip(
                self.corners_ne_m, self.corners_ne_m[1:] + self.corners_ne_m[:1], strict=True
            )
        )

    def nearest_corner(self, north_m: float, east_m: float) -> int:
        """Index (0..3) of the corner nearest a point."""
        dists = [math.dist((north_m, east_m), c) for c in self.corners_ne_m]
        return dists.index(min(dists))


def _segment_distance(p: Ne, a: Ne, b: Ne) -> float:
    abx, aby = b[0] - a[0], b[1] - a[1]
    t = ((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / (abx * abx + aby * aby)
    t = min(max(t, 0.0), 1.0)
    return math.dist(p, (a[0] + t * abx, a[1] + t * aby))
