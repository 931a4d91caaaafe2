"""What the flight covered: the area where a burial could not have been missed, and the holes.

Coverage is measured on the track the vehicle *reported* (LOCAL_POSITION_NED), never on the
plan. A point of the area counts as covered when some reported position lies within the
detection radius (:mod:`companion.detection`) for its height above the snow, and only if
there, at that moment, the vehicle was passing (moving, so that the pulses sample a stretch of
track as the model assumes) with the receiver live (it had delivered a reading or a heartbeat
in the last :data:`LISTEN_S`). Everything else is a hole: the uncovered grid points, grouped
into connected regions, each reported as its convex hull (north/east metres), its area and its
centre.

The model is that of straight passes: a point near the very end of a track, or beside a tight
turn, is credited as if the pass went on. The pattern's lines run past the area's edges by the
turn arcs, so this matters only where a flight stopped short, and then by a few metres.
"""

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.spatial import cKDTree

from avalanche import Parallelogram, TerrainPlane
from companion.coverage import area_grid, convex_hull
from companion.detection import DetectionModel

FloatArray = npt.NDArray[np.float64]
Ne = tuple[float, float]

GRID_M = 2.0
"""Spacing of the points the area is checked on, metres."""
LISTEN_S = 2.0
"""The receiver counts as listening this long after it last delivered anything, seconds."""
MIN_PASS_SPEED_M_S = 0.3
"""Slower than this, the vehicle hovers: its pulses sample a point, not a pass."""
_HEIGHT_BIN_M = 0.5


@dataclass(frozen=True)
class Hole:
    """A connected region of the area not covered: hull (N, 2) north/east metres."""

    centre_ne_m: Ne
    area_m2: float
    polygon_ne_m: tuple[Ne, ...]

    def to_json(self) -> dict[str, object]:
        return {
            "centre_ne_m": [round(c, 2) for c in self.centre_ne_m],
            "area_m2": round(self.area_m2, 1),
            "polygon_ne_m": [[round(n, 2), round(e, 2)] for n, e in self.polygon_ne_m],
        }


@dataclass(frozen=True)
class Coverage:
    """The share of the area covered, and the holes left."""

    fraction: float
    holes: tuple[Hole, ...]


def passing_mask(track_tned: FloatArray) -> npt.NDArray[np.bool_]:
    """Per track sample (t, n, e, d): was the vehicle moving horizontally there?"""
    n = track_tned.shape[0]
    if n < 2:
        return np.zeros(n, dtype=bool)
    dt = np.diff(track_tned[:, 0])
    step = np.hypot(np.diff(track_tned[:, 1]), np.diff(track_tned[:, 2]))
    speed = np.where(dt > 0.0, step / np.where(dt > 0.0, dt, 1.0), 0.0)
    moving = speed >= MIN_PASS_SPEED_M_S
    # A sample counts if the step into it or out of it was a pass.
    out = np.zeros(n, dtype=bool)
    out[1:] |= moving
    out[:-1] |= moving
    return out


def _hull(points: FloatArray, pad_m: float) -> tuple[Ne, ...]:
    """The convex hull of grid points each grown to a square of half-side ``pad_m``."""
    corners = np.array([[-1, -1], [-1, 1], [1, 1], [1, -1]], dtype=float) * pad_m
    grown = (points[:, None, :] + corners[None]).reshape(-1, 2)
    hull = convex_hull(grown)
    return tuple((float(n), float(e)) for n, e in hull)


def covered_points(
    area: Parallelogram,
    terrain: TerrainPlane,
    origin_alt_m: float,
    track_tned: FloatArray,
    listening: npt.NDArray[np.bool_],
    model: DetectionModel,
    grid_m: float = GRID_M,
) -> tuple[npt.NDArray[np.bool_], FloatArray, tuple[int, int], float]:
    """Which of the area's grid points the reported track covered (see the module doc).

    Returns the mask, the grid (N, 2), its shape (rows, columns) and the area of one cell.
    ``track_tned``: (N, 4) vehicle time, north, east, down (local NED metres);
    ``listening``: (N,) whether the receiver was live at each sample.
    """
    grid, shape, cell = area_grid(area, grid_m)
    covered = np.zeros(grid.shape[0], dtype=bool)
    track = np.asarray(track_tned, dtype=float).reshape(-1, 4)
    use = passing_mask(track) & np.asarray(listening, dtype=bool)
    if np.any(use):
        pts = track[use]
        ground_d = terrain.down_m(0.0, 0.0, origin_alt_m) - terrain.grad_n * pts[:, 1]
        ground_d = ground_d - terrain.grad_e * pts[:, 2]
        height = ground_d - pts[:, 3]
        bins = np.floor(np.maximum(height, 0.0) / _HEIGHT_BIN_M).astype(int)
        for b in np.unique(bins):
            lo = b * _HEIGHT_BIN_M
            radius = model.radius_m(lo, lo + _HEIGHT_BIN_M)
            if radius <= 0.0:
                continue
            # Only the points not yet covered are asked about: a point covered stays so.
            open_idx = np.flatnonzero(~covered)
            if open_idx.size == 0:
                break
            tree = cKDTree(pts[bins == b][:, 1:3])
            dist, _ = tree.query(grid[open_idx], distance_upper_bound=radius)
            covered[open_idx[dist <= radius]] = True
    return covered, grid, shape, cell


def flown_fraction(
    area: Parallelogram,
    terrain: TerrainPlane,
    origin_alt_m: float,
    track_tned: FloatArray,
    listening: npt.NDArray[np.bool_],
    model: DetectionModel,
) -> float:
    """:func:`flown_coverage`'s fraction alone (the progress display's), without the holes."""
    covered, *_ = covered_points(area, terrain, origin_alt_m, track_tned, listening, model)
    return float(np.mean(covered))


def flown_coverage(
    area: Parallelogram,
    terrain: TerrainPlane,
    origin_alt_m: float,
    track_tned: FloatArray,
    listening: npt.NDArray[np.bool_],
    model: DetectionModel,
    grid_m: float = GRID_M,
) -> Coverage:
    """Coverage of ``area`` by the reported track, and its holes (see the module doc and
    :func:`covered_points` for the arguments)."""
    covered, grid, shape, cell = covered_points(
        area, terrain, origin_alt_m, track_tned, listening, model, grid_m
    )
    fraction = float(np.mean(covered))
    labels, count = ndimage.label(~covered.reshape(shape), structure=np.ones((3, 3), dtype=int))
    flat = labels.reshape(-1)
    holes = []
    for k in range(1, count + 1):
        members = grid[flat == k]
        centre = members.mean(axis=0)
        holes.append(
            Hole(
                centre_ne_m=(float(centre[0]), float(centre[1])),
                area_m2=float(members.shape[0] * cell),
                polygon_ne_m=_hull(members, 0.5 * grid_m),
            )
        )
    holes.sort(key=lambda h: -h.area_m2)
    return Coverage(fraction, tuple(holes))
