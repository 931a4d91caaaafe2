"""The search pattern: an S-shaped boustrophedon over the parallelogram (seed §IV), pure.

:func:`plan_pattern` lays parallel lines over the area, joins them along its edges into one
S-shaped path, rounds every corner of that polyline with a circular arc, lifts the path onto
the plane ``altitude_m`` above the terrain and ends it at home. The result, a
:class:`Pattern`, holds the exact geometry (lines and arcs, :class:`PatternPath`) that the
trajectory planner time-parametrises, plus the seed's waypoints, the geofence and a coverage
helper.

Layout (all distances horizontal):

- The lines run along the longer pair of edges (fewer turns), ``S = 2·range − overlap`` apart
  measured perpendicular to them (seed eq. 1), clipped to the area, the first one next to the
  edge through the corner nearest the vehicle and starting at that corner's end.
- Where the first line sits: every line covers a strip of width ``S`` centred on it, so the
  standard "half a spacing inside" placement covers a height ``H`` with ``ceil(H / S)`` lines,
  never more than "on the edge" (which wastes half a strip outside the area) whenever
  ``S >= range``. The lines are then centred: the slack of the last, partial strip is split
  between the two outer strips, so both outer lines sit ``c <= S/2`` from their edges and the
  edges get at least the same margin as the middle between two lines. Near an acute corner,
  ``c`` is reduced further so that the corner stays within range of the (rounded) path; if the
  lines then no longer fit at spacing ``S``, every gap but the last is ``S``, the last smaller.
- Turns: every corner of the polyline becomes a tangent circular arc of ``turn_radius_m``;
  where a segment is too short for that, or the turn is sharper than 90°, the radius shrinks so
  that the arc starts no further than ``min(turn_radius_m, range/2)`` before the corner and uses
  at most half of each adjacent segment. Arcs lie inside the triangle of their corner, so the
  path stays inside the convex hull of the area and home (a spline through the raw waypoints
  would bulge out of the area at every 180° turn instead).
- Home ``(0, 0)`` is the last point; the path then runs straight back from the last line.
- Before returning, the coverage is verified at the corners and on a 2 m grid along the side
  edges (elsewhere it follows from the spacing, see :func:`_worst_gap`). An area so sheared
  that the spacing leaves points near its acute corners out of range is refused, naming the
  overlap that would cover it.

Frames: local NED metres from home; the path's parameter ``s`` is the horizontal arc length in
metres (the down coordinate is an affine function of north and east on the terrain plane).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from avalanche import ConfigError, Parallelogram, TerrainPlane
from companion.config import SearchConfig

__all__ = [
    "ArcSegment",
    "LineSegment",
    "Pattern",
    "PatternPath",
    "area_grid",
    "coverage_fraction",
    "plan_pattern",
    "start_corner",
]

Ne = tuple[float, float]
Vec3 = tuple[float, float, float]
FloatArray = NDArray[np.float64]

# Grid spacing of the coverage checks, metres (the report's figure uses the same).
COVERAGE_GRID_M = 2.0
# Points of a path or track are densified to this spacing before distances are taken, metres.
_DENSIFY_M = 0.5
# Corners this much (metres, or share of the distance) farther than the nearest tie with it.
START_TIE_M = 5.0
START_TIE_SHARE = 0.05
# The model's spacing may be narrowed to this share of itself to cover sheared corners.
_MIN_MODEL_SPACING_SHARE = 0.5
# Vertices of the geofence polygon per rounded corner.
_FENCE_ARC_VERTICES = 4
_EPS_M = 1e-6


# ---------------------------------------------------------------------------------------------
# Geometry: the path's primitives


@dataclass(frozen=True)
class LineSegment:
    """A straight piece of the path, horizontal (north, east) metres."""

    start_ne_m: Ne
    end_ne_m: Ne

    @property
    def length_m(self) -> float:
        return math.dist(self.start_ne_m, self.end_ne_m)


@dataclass(frozen=True)
class ArcSegment:
    """A circular piece of the path: ``centre + radius·(cos θ, sin θ)`` in (north, east).

    ``θ`` runs from ``start_angle_rad`` over ``sweep_rad`` (positive: θ grows, i.e. the turn
    is clockwise seen from above, to the right; negative: to the left).
    """

    centre_ne_m: Ne
    radius_m: float
    start_angle_rad: float
    sweep_rad: float

    @property
    def length_m(self) -> float:
        return self.radius_m * abs(self.sweep_rad)

    def point_ne_m(self, angle_rad: float) -> Ne:
        return (
            self.centre_ne_m[0] + self.radius_m * math.cos(angle_rad),
            self.centre_ne_m[1] + self.radius_m * math.sin(angle_rad),
        )


Segment = LineSegment | ArcSegment


@dataclass(frozen=True, eq=False)
class PatternPath:
    """The pattern's exact geometry: tangent-continuous lines and arcs on an offset plane.

    ``segments`` in flight order; ``starts_m[i]`` is the arc length at which segment ``i``
    begins (``starts_m[-1]`` = total length). The down coordinate of a point is
    ``down0_m + down_grad_n·north + down_grad_e·east`` (metres NED): the terrain plane raised by
    the pattern altitude. The parameter ``s`` of every method is the horizontal arc length,
    metres, from the path's start; derivatives are with respect to ``s``.
    """

    segments: tuple[Segment, ...]
    starts_m: tuple[float, ...]
    down0_m: float
    down_grad_n: float
    down_grad_e: float

    @classmethod
    def build(
        cls, segments: Sequence[Segment], down0_m: float, down_grad_n: float, down_grad_e: float
    ) -> PatternPath:
        starts = [0.0]
        for seg in segments:
            starts.append(starts[-1] + seg.length_m)
        return cls(tuple(segments), tuple(starts), down0_m, down_grad_n, down_grad_e)

    @property
    def length_m(self) -> float:
        """Horizontal length of the whole path, metres."""
        return self.starts_m[-1]

    def _locate(self, s_m: float) -> int:
        starts = self.starts_m
        lo, hi = 0, len(self.segments) - 1
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if starts[mid] <= s_m:
                lo = mid
            else:
                hi = mid - 1
        return lo

    def eval(self, s_m: float) -> tuple[Vec3, Vec3, Vec3]:
        """Position (NED m), first and second derivative with respect to ``s`` at ``s_m``.

        ``s_m`` is clamped to ``[0, length_m]``. Pure Python floats: this runs every tick.
        """
        s_m = min(max(s_m, 0.0), self.length_m)
        i = self._locate(s_m)
        seg = self.segments[i]
        u = s_m - self.starts_m[i]
        if isinstance(seg, LineSegment):
            (n0, e0), (n1, e1) = seg.start_ne_m, seg.end_ne_m
            length = seg.length_m
            tn, te = (n1 - n0) / length, (e1 - e0) / length
            n, e = n0 + tn * u, e0 + te * u
            cn = ce = 0.0
        else:
            sign = 1.0 if seg.sweep_rad >= 0.0 else -1.0
            r = seg.radius_m
            theta = seg.start_angle_rad + sign * u / r
            c, s = math.cos(theta), math.sin(theta)
            n, e = seg.centre_ne_m[0] + r * c, seg.centre_ne_m[1] + r * s
            tn, te = -sign * s, sign * c
            cn, ce = -c / r, -s / r
        gn, ge = self.down_grad_n, self.down_grad_e
        return (
            (n, e, self.down0_m + gn * n + ge * e),
            (tn, te, gn * tn + ge * te),
            (cn, ce, gn * cn + ge * ce),
        )

    def eval_array(self, s_m: FloatArray | float, order: int = 0) -> FloatArray:
        """Vectorised :meth:`eval`: shape (N, 3) of the ``order``-th derivative (0, 1, 2)."""
        s = np.clip(np.atleast_1d(np.asarray(s_m, dtype=float)), 0.0, self.length_m)
        idx = np.clip(
            np.searchsorted(np.asarray(self.starts_m), s, side="right") - 1,
            0,
            len(self.segments) - 1,
        )
        out = np.zeros((s.shape[0], 3))
        # The samples of each segment, found in one sort (not a mask per segment: a long path
        # has hundreds of segments and tens of thousands of samples).
        by_segment = np.argsort(idx, kind="stable")
        bounds = np.searchsorted(idx[by_segment], np.arange(len(self.segments) + 1))
        for i, seg in enumerate(self.segments):
            if bounds[i] == bounds[i + 1]:
                continue
            rows = by_segment[bounds[i] : bounds[i + 1]]
            u = s[rows] - self.starts_m[i]
            if isinstance(seg, LineSegment):
                p0 = np.asarray(seg.start_ne_m)
                t = (np.asarray(seg.end_ne_m) - p0) / seg.length_m
                if order == 0:
                    out[rows, :2] = p0 + u[:, None] * t
                elif order == 1:
                    out[rows, :2] = t
                # order 2: zero on a line
            else:
                sign = 1.0 if seg.sweep_rad >= 0.0 else -1.0
                r = seg.radius_m
                theta = seg.start_angle_rad + sign * u / r
                c, sn = np.cos(theta), np.sin(theta)
                if order == 0:
                    out[rows, 0] = seg.centre_ne_m[0] + r * c
                    out[rows, 1] = seg.centre_ne_m[1] + r * sn
                elif order == 1:
                    out[rows, 0] = -sign * sn
                    out[rows, 1] = sign * c
                else:
                    out[rows, 0] = -c / r
                    out[rows, 1] = -sn / r
        out[:, 2] = self.down_grad_n * out[:, 0] + self.down_grad_e * out[:, 1]
        if order == 0:
            out[:, 2] += self.down0_m
        return out

    def breakpoints_m(
        self,
        max_arc_step_rad: float,
        line_step_m: float,
        junction_gap_m: float = 1e-3,
        line_end_zone_m: float = math.inf,
    ) -> FloatArray:
        """A grid of ``s`` for the planner, metres: lines split at most ``line_step_m`` apart,
        arcs at most ``max_arc_step_rad`` of turn apart.

        The curvature jumps where a line meets an arc, and a grid point there would see only
        one side of it (the planner checks each interval at both of its ends): each junction
        gets two points ``junction_gap_m`` apart instead, one on either side.

        ``line_end_zone_m``: a line longer than twice this keeps the ``line_step_m`` grid only
        within this distance of either end, and none in between (for a planner whose solution
        is known to be constant there).
        """
        pts = [0.0]
        n = len(self.segments)
        for i, seg in enumerate(self.segments):
            s0, s1 = self.starts_m[i], self.starts_m[i + 1]
            if isinstance(seg, LineSegment):
                k = max(1, math.ceil(seg.length_m / line_step_m - 1e-9))
            else:
                k = max(1, math.ceil(abs(seg.sweep_rad) / max_arc_step_rad - 1e-9))
            inner = np.linspace(s0, s1, k + 1)[1:-1].tolist()
            if isinstance(seg, LineSegment) and seg.length_m > 2.0 * line_end_zone_m:
                inner = [s for s in inner if min(s - s0, s1 - s) <= line_end_zone_m]
            gap = 0.5 * junction_gap_m if seg.length_m > 4.0 * junction_gap_m else 0.0
            if i > 0 and gap > 0.0:
                pts.append(s0 + gap)
            pts.extend(inner)
            pts.append(s1 - gap if i < n - 1 else s1)
        out = np.asarray(pts)
        return out[np.concatenate([[True], np.diff(out) > 0.0])]

    def sample_ne_m(self, spacing_m: float) -> FloatArray:
        """Points along the path at most ``spacing_m`` apart, (N, 2) north/east metres."""
        k = max(1, math.ceil(self.length_m / spacing_m))
        s = np.linspace(0.0, self.length_m, k + 1)
        return self.eval_array(s)[:, :2]


# ---------------------------------------------------------------------------------------------
# Coverage


def area_grid(area: Parallelogram, spacing_m: float) -> tuple[FloatArray, tuple[int, int], float]:
    """Points over the area (its boundary included) at most ~``spacing_m`` apart, (N, 2) north
    and east metres, row by row; the grid's shape (rows, columns); the area of one cell, m²."""
    a, b, _, d = (np.asarray(c, dtype=float) for c in area.corners_ne_m)
    ab, ad = b - a, d - a
    nu = max(1, math.ceil(float(np.linalg.norm(ab)) / spacing_m))
    nv = max(1, math.ceil(float(np.linalg.norm(ad)) / spacing_m))
    u, v = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), np.linspace(0.0, 1.0, nv + 1))
    points = a + u.reshape(-1, 1) * ab + v.reshape(-1, 1) * ad
    cell = abs(float(ab[0] * ad[1] - ab[1] * ad[0])) / (nu * nv)
    return points, (nv + 1, nu + 1), cell


def _side_bands_ne_m(
    p0: FloatArray, line_vec: FloatArray, side_vec: FloatArray, band_m: float, spacing_m: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Grid points of the parallelogram ``p0 + u·line_vec + v·side_vec`` whose along-line
    distance from the side edge ``u = 0`` or ``u = 1`` is at most ``band_m``, (N, 2), and which
    of them lie on those edges."""
    length = float(np.linalg.norm(line_vec))
    nu = max(1, math.ceil(length / spacing_m))
    nv = max(1, math.ceil(float(np.linalg.norm(side_vec)) / spacing_m))
    u = np.linspace(0.0, 1.0, nu + 1)
    u = u[(u * length <= band_m) | ((1.0 - u) * length <= band_m)]
    uu, vv = np.meshgrid(u, np.linspace(0.0, 1.0, nv + 1))
    on_edge = (uu == 0.0) | (uu == 1.0)
    return p0 + uu.reshape(-1, 1) * line_vec + vv.reshape(-1, 1) * side_vec, on_edge.reshape(-1)


def _densify(track_ne_m: FloatArray, spacing_m: float) -> FloatArray:
    """The polyline's vertices plus points on its segments, at most ``spacing_m`` apart."""
    if track_ne_m.shape[0] < 2:
        return track_ne_m
    seg = np.diff(track_ne_m, axis=0)
    counts = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / spacing_m).astype(int))
    if int(counts.max()) == 1:
        return track_ne_m
    starts = np.repeat(track_ne_m[:-1], counts, axis=0)
    steps = np.repeat(seg / counts[:, None], counts, axis=0)
    offsets = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.vstack([starts + offsets[:, None] * steps, track_ne_m[-1:]])


def _distances_to(points_ne_m: FloatArray, track_ne_m: FloatArray, bound_m: float) -> FloatArray:
    """Horizontal distance from each point to the nearest point of a densified polyline
    (``inf`` beyond ``bound_m``), metres; at most ``_DENSIFY_M / 2`` more than the truth."""
    return _nearest_m(points_ne_m, _densify(track_ne_m, _DENSIFY_M), bound_m)


def _nearest_m(points_ne_m: FloatArray, cloud_ne_m: FloatArray, bound_m: float) -> FloatArray:
    """Horizontal distance from each point to the nearest of ``cloud_ne_m`` (``inf`` beyond
    ``bound_m``), metres."""
    dist, _ = cKDTree(cloud_ne_m).query(points_ne_m, distance_upper_bound=bound_m)
    return np.asarray(dist, dtype=float)


def coverage_fraction(
    area: Parallelogram,
    track_ne_m: FloatArray,
    range_m: float,
    grid_m: float = COVERAGE_GRID_M,
) -> float:
    """Share of the area within ``range_m`` (horizontal metres) of a polyline.

    ``track_ne_m``: (N, 2) north/east metres, e.g. the flown track. The area is sampled on a
    grid about ``grid_m`` apart; the polyline is densified to 0.5 m, so a point counts as
    covered if it lies within ``range_m`` of a point of the densified track.
    """
    track = np.asarray(track_ne_m, dtype=float).reshape(-1, 2)
    if track.shape[0] == 0:
        return 0.0
    grid, _, _ = area_grid(area, grid_m)
    return float(np.mean(_distances_to(grid, track, range_m) <= range_m))


# ---------------------------------------------------------------------------------------------
# The pattern


@dataclass(frozen=True, eq=False)
class Pattern:
    """A planned search pattern.

    ``path``: the exact geometry, from the first line's start to home. ``waypoints_ned_m``:
    (N, 3) NED metres, one every ``step_m`` of horizontal arc length along the path (the seed's
    waypoint density), the last one home. ``lines_ne_m``: (n_lines, 2, 2) start and end of each
    search line, north/east metres, in flight order. ``line_spacing_m``: the distance between
    neighbouring lines (2·range − overlap; only the last gap may be smaller, near an acute
    corner). ``line_yaw_rad``: direction of the first line, radians clockwise from north.
    ``fence_ne_m``: (K, 2) north/east metres, an inclusion polygon (clockwise seen from above):
    the convex hull of the area grown by the fence margin and of a disc of that margin around
    home (the vehicle takes off and lands there). ``range_m``: the sensor range the pattern
    covers with, metres; ``step_m``: the waypoint step, metres.
    """

    area: Parallelogram
    path: PatternPath
    waypoints_ned_m: FloatArray
    lines_ne_m: FloatArray
    line_spacing_m: float
    line_yaw_rad: float
    fence_ne_m: FloatArray
    range_m: float
    step_m: float

    @property
    def n_lines(self) -> int:
        return int(self.lines_ne_m.shape[0])

    @property
    def length_m(self) -> float:
        return self.path.length_m

    @property
    def start_ned_m(self) -> Vec3:
        """Where the pattern begins (the first line's start), NED metres."""
        return self.path.eval(0.0)[0]

    def coverage_fraction(self, track_ne_m: FloatArray, range_m: float | None = None) -> float:
        """Share of the area within ``range_m`` (default: the sensor range) of a polyline
        (N, 2) north/east metres, e.g. the flown track; see :func:`coverage_fraction`."""
        return coverage_fraction(
            self.area, track_ne_m, self.range_m if range_m is None else range_m
        )


def _unit(v: FloatArray) -> FloatArray:
    return v / float(np.linalg.norm(v))


def _cross(a: FloatArray, b: FloatArray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _max_edge_offset_m(
    spacing_m: float, range_m: float, tangent_cap_m: float, sin_alpha: float
) -> float:
    """Largest distance of an outer line from its edge that keeps both corners of the edge in
    range: ``(T + c·cot α)² + c² <= range²`` (T: how far a turn's arc starts before the line's
    end, α: the acute angle of the area), capped at half a spacing."""
    cot = math.sqrt(max(1.0 - sin_alpha**2, 0.0)) / sin_alpha
    s2 = sin_alpha**2
    t = tangent_cap_m
    disc = t * t * cot * cot + (range_m**2 - t * t) / s2
    c = s2 * (-t * cot + math.sqrt(max(disc, 0.0)))
    return min(0.5 * spacing_m, max(c, 0.0))


def _line_offsets_m(height_m: float, spacing_m: float, c_max_m: float) -> list[float]:
    """Perpendicular offsets of the lines from the start edge, metres (see the module doc)."""
    if height_m <= 2.0 * c_max_m:
        return [0.5 * height_m]
    n = math.ceil((height_m - 2.0 * c_max_m) / spacing_m - 1e-9) + 1
    if (n - 1) * spacing_m <= height_m:
        c = 0.5 * (height_m - (n - 1) * spacing_m)
        return [c + k * spacing_m for k in range(n)]
    # Near an acute corner: keep the spacing, and let only the last gap be smaller.
    return [c_max_m + k * spacing_m for k in range(n - 1)] + [height_m - c_max_m]


def _fillet(vertices: list[FloatArray], radius_m: float, tangent_cap_m: float) -> list[Segment]:
    """Replace every interior corner of a polyline by a tangent circular arc."""
    m = len(vertices) - 1
    dirs = [_unit(vertices[i + 1] - vertices[i]) for i in range(m)]
    lengths = [float(np.linalg.norm(vertices[i + 1] - vertices[i])) for i in range(m)]
    # Each corner i (1..m-1): tangent length, arc or None.
    tangents = [0.0] * (m + 1)
    arcs: list[ArcSegment | None] = [None] * (m + 1)
    for i in range(1, m):
        d_in, d_out = dirs[i - 1], dirs[i]
        cos_turn = max(-1.0, min(1.0, float(d_in @ d_out)))
        turn = math.acos(cos_turn)
        if turn < 1e-9:
            continue
        half_tan = math.tan(0.5 * turn)
        t = min(radius_m * half_tan, tangent_cap_m, 0.5 * lengths[i - 1], 0.5 * lengths[i])
        r = t / half_tan
        if r < 1e-6:
            # Only a reversal (home straight behind the last line) leaves no room for an arc;
            # the corner stays, and the setpoint stream smooths it within the limits.
            continue
        sign = 1.0 if _cross(d_in, d_out) > 0.0 else -1.0
        p_in = vertices[i] - t * d_in
        normal = sign * np.array([-d_in[1], d_in[0]])
        centre = p_in + r * normal
        start = math.atan2(p_in[1] - centre[1], p_in[0] - centre[0])
        tangents[i] = t
        arcs[i] = ArcSegment((float(centre[0]), float(centre[1])), r, start, sign * turn)
    segments: list[Segment] = []
    for i in range(m):
        a = vertices[i] + tangents[i] * dirs[i]
        b = vertices[i + 1] - tangents[i + 1] * dirs[i]
        if float(np.linalg.norm(b - a)) > _EPS_M:
            segments.append(LineSegment((float(a[0]), float(a[1])), (float(b[0]), float(b[1]))))
        arc = arcs[i + 1]
        if arc is not None:
            segments.append(arc)
    return segments


def convex_hull(points: FloatArray) -> FloatArray:
    """Andrew's monotone chain: the hull's vertices in counter-clockwise (x=north, y=east)."""
    pts = sorted({(float(p[0]), float(p[1])) for p in points})

    def half(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:
            while (
                len(out) >= 2
                and (
                    (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                    - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])
                )
                <= 0.0
            ):
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    return np.asarray(lower[:-1] + upper[:-1])


def _rounded_disc(centre: FloatArray, radius_m: float, n: int) -> FloatArray:
    """Vertices of a polygon circumscribed about a disc (so that it contains the disc)."""
    angles = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    r = radius_m / math.cos(math.pi / n)
    return centre + r * np.column_stack([np.cos(angles), np.sin(angles)])


def _fence(area: Parallelogram, margin_m: float) -> FloatArray:
    """The hull of the area grown by ``margin_m`` (round corners, circumscribed) and home."""
    n = 4 * _FENCE_ARC_VERTICES
    discs = [_rounded_disc(np.asarray(c), margin_m, n) for c in area.corners_ne_m]
    discs.append(_rounded_disc(np.zeros(2), margin_m, n))
    return convex_hull(np.vstack(discs))


def start_corner(area: Parallelogram, start_ne_m: tuple[float, float]) -> int:
    """The corner the pattern starts from: the nearest, with a rule for near ties.

    Corners within :data:`START_TIE_M` (or :data:`START_TIE_SHARE` of the distance) of the
    nearest count as equally near, and of those the first in the area's order is taken: with
    home midway between two corners, a centimetre of GNSS error must not flip the pattern.
    """
    dists = [math.dist(start_ne_m, c) for c in area.corners_ne_m]
    nearest = min(dists)
    tie = max(START_TIE_M, START_TIE_SHARE * nearest)
    return next(i for i, d in enumerate(dists) if d <= nearest + tie)


@dataclass(frozen=True)
class _Frame:
    """The area seen from the start corner: ``p0 + u·line_vec + v·side_vec``, u, v in [0, 1];
    ``height_m`` between the two line-parallel edges, ``sin_alpha`` of the acute corner angle
    between the lines and the side edges."""

    p0: FloatArray
    line_vec: FloatArray
    side_vec: FloatArray
    height_m: float
    sin_alpha: float

    @classmethod
    def of(cls, area: Parallelogram, start_ne_m: tuple[float, float]) -> _Frame:
        corners = [np.asarray(c, dtype=float) for c in area.corners_ne_m]
        i0 = start_corner(area, start_ne_m)
        # Neighbours of corner i along AB (and DC) and along AD (and BC).
        along_ab = i0 + 1 if i0 % 2 == 0 else i0 - 1
        along_ad = (i0 + 3) % 4 if i0 % 2 == 0 else (i0 + 1) % 4
        p0 = corners[i0]
        ab, ad = corners[along_ab] - p0, corners[along_ad] - p0
        # Lines along the longer edges: fewer lines, so fewer turns.
        line_vec, side_vec = (ab, ad) if np.linalg.norm(ab) >= np.linalg.norm(ad) else (ad, ab)
        height = abs(_cross(_unit(line_vec), side_vec))
        return cls(p0, line_vec, side_vec, height, height / float(np.linalg.norm(side_vec)))


def _layout(
    frame: _Frame,
    spacing_m: float,
    range_m: float,
    radius_m: float,
    tangent_cap_m: float,
    down: tuple[float, float, float],
) -> tuple[list[tuple[FloatArray, FloatArray]], PatternPath]:
    """The lines (start, end) in flight order and the rounded path through them to home."""
    c_max = _max_edge_offset_m(spacing_m, range_m, tangent_cap_m, frame.sin_alpha)
    lines = []
    for k, y in enumerate(_line_offsets_m(frame.height_m, spacing_m, c_max)):
        a = frame.p0 + (y / frame.height_m) * frame.side_vec
        b = a + frame.line_vec
        lines.append((a, b) if k % 2 == 0 else (b, a))
    vertices: list[FloatArray] = [p for line in lines for p in line]
    home = np.zeros(2)
    if float(np.linalg.norm(vertices[-1] - home)) > _EPS_M:
        vertices.append(home)
    path = PatternPath.build(_fillet(vertices, radius_m, tangent_cap_m), *down)
    return lines, path


def _worst_gap(
    area: Parallelogram,
    frame: _Frame,
    path: PatternPath,
    spacing_m: float,
    range_m: float,
    tangent_cap_m: float,
    first_above_m: float = math.inf,
) -> tuple[float, FloatArray]:
    """The largest distance from a point of the area to the path, metres, and that point.

    A point whose along-line distance from both side edges exceeds ``T + (S/2)·|cot α|``
    (``T``: the tangent cap) lies at most ``S/2 < range`` across from the straight part of its
    nearest line, so only the corners and two bands along the side edges need checking, on
    the 2 m grid (``inf``: farther than range + spacing). Only the path's points near the side
    edges can be that close to a checked point: one within ``D`` of it lies at most
    ``D / sin α`` farther along the lines from the side edge (the rest are left out of the
    search, which gives the same distances).

    ``first_above_m``: a caller that only asks whether the gap exceeds this gets, if a corner
    or a point on a side edge (where a gap between two turns opens first) is farther than
    that, that point's distance instead of the worst.
    """
    cot_alpha = math.sqrt(max(1.0 - frame.sin_alpha**2, 0.0)) / frame.sin_alpha
    band = tangent_cap_m + 0.5 * spacing_m * cot_alpha + COVERAGE_GRID_M
    bands, on_edge = _side_bands_ne_m(
        frame.p0, frame.line_vec, frame.side_vec, band, COVERAGE_GRID_M
    )
    check = np.vstack([np.asarray(area.corners_ne_m), bands])
    bound = range_m + spacing_m
    reach = (band + bound / frame.sin_alpha) / float(np.linalg.norm(frame.line_vec))
    tree = cKDTree(_samples_near_side_edges(path, frame, reach))
    if math.isfinite(first_above_m):
        first = check[np.concatenate([np.ones(4, dtype=bool), on_edge])]
        dist = np.asarray(tree.query(first, distance_upper_bound=bound)[0], dtype=float)
        worst = int(np.argmax(dist))
        if dist[worst] > first_above_m:
            return float(dist[worst]), first[worst]
    dist = np.asarray(tree.query(check, distance_upper_bound=bound)[0], dtype=float)
    worst = int(np.argmax(dist))
    return float(dist[worst]), check[worst]


def _along(frame: _Frame, points_ne_m: FloatArray) -> FloatArray:
    """Each point's oblique coordinate ``u`` along the lines (0 on the start side edge, 1 on
    the other)."""
    line_n, line_e = frame.line_vec
    side_n, side_e = frame.side_vec
    rel = points_ne_m - frame.p0
    return np.asarray(
        (rel[:, 0] * side_e - rel[:, 1] * side_n) / (line_n * side_e - line_e * side_n)
    )


def _samples_near_side_edges(path: PatternPath, frame: _Frame, reach: float) -> FloatArray:
    """The path's points ``_DENSIFY_M`` apart whose ``u`` is within ``reach`` of a side edge.

    The samples are those of ``path.sample_ne_m(_DENSIFY_M)``, but only the ones that can be
    near are evaluated: on a line ``u`` runs linearly, so its far middle is left out by arc
    length before any point is computed (a long line is almost all middle); the turns are
    evaluated whole. The exact test on the evaluated points then keeps the same points as
    testing every sample would.
    """
    k = max(1, math.ceil(path.length_m / _DENSIFY_M))
    s = np.linspace(0.0, path.length_m, k + 1)
    keep = np.zeros(s.shape[0], dtype=bool)
    starts = path.starts_m
    # A sample this close (in u) to the threshold is evaluated and tested exactly.
    slack = 1e-6
    for i, seg in enumerate(path.segments):
        lo, hi = np.searchsorted(s, (starts[i], starts[i + 1]), side="left")
        hi = min(int(hi) + 1, s.shape[0])
        if not isinstance(seg, LineSegment):
            keep[lo:hi] = True
            continue
        u0, u1 = _along(frame, np.asarray([seg.start_ne_m, seg.end_ne_m]))
        u = u0 + (u1 - u0) * (s[lo:hi] - starts[i]) / max(seg.length_m, _EPS_M)
        keep[lo:hi] |= (u <= reach + slack) | (u >= 1.0 - reach - slack)
    points = path.eval_array(s[keep])[:, :2]
    u = _along(frame, points)
    near = (u <= reach) | (u >= 1.0 - reach)
    return points[near] if near.any() else path.sample_ne_m(_DENSIFY_M)


def _too_sheared(
    gap_m: float,
    point: FloatArray,
    spacing_m: float,
    range_m: float,
    sensor_range_m: float,
    frame: _Frame,
    gap_at: Callable[[float], float],
) -> ConfigError:
    """The error for a pattern that leaves ``point`` ``gap_m`` from its path, with the
    overlap that would cover it (the smallest whole metre for which ``gap_at(spacing)`` is in
    range), or the advice to split the area."""
    far = f"{gap_m:.1f} m" if math.isfinite(gap_m) else f"more than {range_m + spacing_m:g} m"
    alpha_deg = math.degrees(math.asin(min(frame.sin_alpha, 1.0)))
    overlap = 2.0 * sensor_range_m - spacing_m
    need = next(
        (
            more
            for more in np.arange(math.floor(overlap) + 1.0, 2.0 * sensor_range_m, 1.0)
            if gap_at(2.0 * sensor_range_m - more) <= range_m
        ),
        None,
    )
    remedy = f"raise sensor.overlap_m to {need:g}" if need is not None else "split the area"
    return ConfigError(
        "sensor.overlap_m",
        f"{overlap:g} leaves the point ({point[0]:.1f}, {point[1]:.1f}) m of the "
        f"area {far} from the pattern, beyond range_m {range_m:g}: the area is too sheared "
        f"(corner angle {alpha_deg:.0f}°) for the line spacing {spacing_m:g} m; {remedy}",
    )


def plan_pattern(
    area: Parallelogram,
    terrain: TerrainPlane,
    home_alt_m: float,
    start_ne_m: tuple[float, float],
    config: SearchConfig,
) -> Pattern:
    """Plan the S-shaped search pattern over ``area``, ending at home (see the module doc).

    Args:
        area: the search area, local (north, east) metres from home.
        terrain: the terrain plane (altitudes AMSL).
        home_alt_m: the home altitude AMSL, metres (the origin of the NED frame's down axis).
        start_ne_m: where the vehicle is, (north, east) metres: the pattern starts at the area's
            corner nearest to it.
        config: the search configuration (sensor range and overlap, pattern shape).

    Raises:
        ConfigError: (``sensor.overlap_m``) the area is so sheared that the line spacing
            leaves points of it out of range near its acute corners; the message names the
            point and the overlap that would cover it.
    """
    sensor, pattern_cfg = config.sensor, config.pattern
    spacing = config.line_spacing_m
    # The radius every point must lie within: the guaranteed detection radius for the
    # pattern the model spaces, the horizontal range for one the team spaced by hand.
    range_m = sensor.range_m if sensor.overlap_m is not None else config.coverage_radius_m
    frame = _Frame.of(area, start_ne_m)
    tangent_cap = min(pattern_cfg.turn_radius_m, 0.5 * range_m)
    down = (
        terrain.down_m(0.0, 0.0, home_alt_m) - pattern_cfg.altitude_m,
        -terrain.grad_n,
        -terrain.grad_e,
    )

    def attempt(
        spacing_m: float,
    ) -> tuple[list[tuple[FloatArray, FloatArray]], PatternPath, float, FloatArray]:
        lines, path = _layout(
            frame, spacing_m, range_m, pattern_cfg.turn_radius_m, tangent_cap, down
        )
        gap, point = _worst_gap(area, frame, path, spacing_m, range_m, tangent_cap, range_m)
        return lines, path, gap, point

    lines, path, gap, point = attempt(spacing)
    if sensor.overlap_m is None:
        # The spacing is the model's to choose: narrow it until the corners are covered too.
        while gap > range_m and spacing > _MIN_MODEL_SPACING_SHARE * config.line_spacing_m:
            spacing -= 1.0
            lines, path, gap, point = attempt(spacing)
    if gap > range_m:
        # The worst point, not the first found beyond range, for the message.
        gap, point = _worst_gap(area, frame, path, spacing, range_m, tangent_cap)
        raise _too_sheared(
            gap, point, spacing, range_m, sensor.range_m, frame, lambda s: attempt(s)[2]
        )

    k = max(1, math.ceil(path.length_m / pattern_cfg.step_m - 1e-9))
    s = np.minimum(np.arange(k + 1) * pattern_cfg.step_m, path.length_m)
    t_hat = _unit(frame.line_vec)
    return Pattern(
        area=area,
        path=path,
        waypoints_ned_m=path.eval_array(s),
        lines_ne_m=np.asarray([[a, b] for a, b in lines]),
        line_spacing_m=spacing,
        line_yaw_rad=math.atan2(float(t_hat[1]), float(t_hat[0])),
        fence_ne_m=_fence(area, pattern_cfg.fence_margin_m),
        range_m=range_m,
        step_m=pattern_cfg.step_m,
    )
