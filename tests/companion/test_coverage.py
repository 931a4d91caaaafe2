"""The boustrophedon: spacing, full coverage, start corner, shape, altitude, fence, home.

Most geometry tests plan with the seed's spacing (``overlap_m`` 20: lines 80 m apart, every
point within the 50 m range), as a team that sets the overlap does; the default, the spacing
the detection model guarantees, has tests of its own below.
"""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from avalanche import ConfigError, Parallelogram, TerrainPlane
from companion.config import SearchConfig, parse_search_config
from companion.coverage import ArcSegment, LineSegment, Pattern, plan_pattern, start_corner
from companion.coverage import area_grid as grid_of
from companion.flown import covered_points, flown_coverage, flown_fraction, passing_mask

HOME_ALT_M = 2600.0
FLAT = TerrainPlane.flat(HOME_ALT_M)
# Distances to the path are taken to points 0.25 m apart on it: at most 0.125 m too long.
SAMPLING_TOL_M = 0.13


def config(**sections: dict[str, float]) -> SearchConfig:
    data: dict[str, object] = {"area": {"corners_ne_m": [[0, 0], [0, 1], [1, 1], [1, 0]]}}
    data.update(sections)
    return parse_search_config(data)


DEFAULT = config(sensor={"overlap_m": 20.0})
MODEL = config()


def parallelogram(
    rotate_deg: float = 0.0,
    shear_m: float = 0.0,
    height_m: float = 150.0,
    length_m: float = 300.0,
    offset_ne_m: tuple[float, float] = (20.0, -150.0),
) -> Parallelogram:
    """``height`` north by ``length`` east, its north edge shifted east by ``shear``, then
    rotated about its first corner and placed at ``offset`` (the default: the default area)."""
    th = math.radians(rotate_deg)
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    base = np.array([[0, 0], [0, length_m], [height_m, length_m + shear_m], [height_m, shear_m]])
    return Parallelogram.from_corners((base @ rot.T + np.asarray(offset_ne_m)).tolist())


AREAS = {
    "default": parallelogram(),
    "rotated 30°": parallelogram(30.0),
    "rotated -60°": parallelogram(-60.0),
    "sheared 60 m": parallelogram(shear_m=60.0),
    "sheared 45°, rotated 20°": parallelogram(20.0, shear_m=150.0),
    "tall": parallelogram(height_m=400.0, length_m=120.0),
    "far away": parallelogram(10.0, offset_ne_m=(300.0, 200.0)),
    "small": parallelogram(height_m=40.0, length_m=60.0),
}


def dense_path_ne(pattern: Pattern) -> np.ndarray:
    return pattern.path.sample_ne_m(0.25)


def distances(points: np.ndarray, pattern: Pattern) -> np.ndarray:
    dist, _ = cKDTree(dense_path_ne(pattern)).query(points)
    return np.asarray(dist)


def area_grid(area: Parallelogram, spacing_m: float = 2.0) -> np.ndarray:
    a, b, _, d = (np.asarray(c) for c in area.corners_ne_m)
    nu = math.ceil(np.linalg.norm(b - a) / spacing_m)
    nv = math.ceil(np.linalg.norm(d - a) / spacing_m)
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
    return a + u.reshape(-1, 1) * (b - a) + v.reshape(-1, 1) * (d - a)


def plan(
    area: Parallelogram,
    start: tuple[float, float] = (0.0, 0.0),
    *,
    terrain: TerrainPlane = FLAT,
    cfg: SearchConfig = DEFAULT,
) -> Pattern:
    return plan_pattern(area, terrain, HOME_ALT_M, start, cfg)


def inside_convex(polygon: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Whether each point lies inside a convex polygon (either orientation), 1 mm slack."""
    edges = np.roll(polygon, -1, axis=0) - polygon
    rel = points[:, None, :] - polygon[None, :, :]
    cross = edges[None, :, 0] * rel[:, :, 1] - edges[None, :, 1] * rel[:, :, 0]
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    signed = cross / lengths
    return np.all(signed >= -1e-3, axis=1) | np.all(signed <= 1e-3, axis=1)


@pytest.mark.parametrize("name", AREAS)
def test_neighbouring_lines_are_two_ranges_minus_overlap_apart(name: str) -> None:
    pattern = plan(AREAS[name])
    spacing = 2 * DEFAULT.sensor.range_m - 20.0
    assert pattern.line_spacing_m == spacing
    lines = pattern.lines_ne_m
    gaps = []
    for k in range(pattern.n_lines - 1):
        (a, b), p = lines[k], lines[k + 1][0]
        t = (b - a) / np.linalg.norm(b - a)
        gaps.append(abs(t[0] * (p - a)[1] - t[1] * (p - a)[0]))
    if name == "sheared 45°, rotated 20°":
        # Near 45° corners the outer lines move closer to the edges (to keep the corners in
        # range): the spacing holds but for the last gap, which is smaller.
        assert gaps[:-1] == pytest.approx([spacing] * (len(gaps) - 1), abs=1e-9)
        assert 0.0 < gaps[-1] < spacing
    else:
        assert gaps == pytest.approx([spacing] * len(gaps), abs=1e-9)


@pytest.mark.parametrize("name", AREAS)
def test_every_corner_and_every_point_of_the_area_comes_within_range(name: str) -> None:
    area = AREAS[name]
    pattern = plan(area)
    range_m = DEFAULT.sensor.range_m
    assert distances(np.asarray(area.corners_ne_m), pattern).max() <= range_m + SAMPLING_TOL_M
    assert distances(area_grid(area), pattern).max() <= range_m + SAMPLING_TOL_M
    assert pattern.coverage_fraction(dense_path_ne(pattern)) == 1.0


@pytest.mark.parametrize(
    ("height_m", "lines"), [(40.0, 1), (80.0, 1), (150.0, 2), (160.0, 2), (161.0, 3), (400.0, 5)]
)
def test_the_fewest_lines_cover_the_area(height_m: float, lines: int) -> None:
    # Each line covers a strip of the spacing (80 m): ceil(height / 80) lines.
    area = parallelogram(height_m=height_m, length_m=500.0)
    pattern = plan(area)
    assert pattern.n_lines == lines
    assert distances(area_grid(area), pattern).max() <= 50.0 + SAMPLING_TOL_M


@pytest.mark.parametrize("name", ["default", "rotated 30°", "sheared 60 m", "tall"])
@pytest.mark.parametrize("corner", [0, 1, 2, 3])
def test_the_pattern_starts_at_the_corner_nearest_the_vehicle(name: str, corner: int) -> None:
    area = AREAS[name]
    c = np.asarray(area.corners_ne_m[corner])
    outward = c - np.asarray(area.centre_ne_m)
    vehicle = c + 40.0 * outward / np.linalg.norm(outward)
    pattern = plan(area, (float(vehicle[0]), float(vehicle[1])))
    start = pattern.waypoints_ned_m[0, :2]
    assert area.nearest_corner(float(start[0]), float(start[1])) == corner
    # ... and on the line through that corner's end of the area, less than half a spacing in.
    assert np.linalg.norm(start - c) <= 0.5 * pattern.line_spacing_m / math.sin(math.radians(45))


@pytest.mark.parametrize("name", AREAS)
def test_lines_run_along_the_longer_edges(name: str) -> None:
    area = AREAS[name]
    a, b, _, d = (np.asarray(c) for c in area.corners_ne_m)
    longer = b - a if np.linalg.norm(b - a) >= np.linalg.norm(d - a) else d - a
    pattern = plan(area)
    for start, end in pattern.lines_ne_m:
        along = end - start
        assert np.linalg.norm(along) == pytest.approx(np.linalg.norm(longer))
        assert abs(along[0] * longer[1] - along[1] * longer[0]) < 1e-6 * np.linalg.norm(longer) ** 2


@pytest.mark.parametrize("name", AREAS)
def test_the_search_stays_inside_the_area_and_everything_inside_the_fence(name: str) -> None:
    area = AREAS[name]
    pattern = plan(area)
    path = pattern.path
    # Everything up to the end of the last line (before the turn towards home) is inside.
    last_line_end = (
        path.starts_m[-3] if isinstance(path.segments[-2], ArcSegment) else path.starts_m[-2]
    )
    s = np.linspace(0.0, last_line_end, 4000)
    search = path.eval_array(s)[:, :2]
    assert max(area.distance_outside_m(n, e) for n, e in search) <= 1e-6
    every = dense_path_ne(pattern)
    assert inside_convex(pattern.fence_ne_m, every).all()
    assert max(area.distance_outside_m(n, e) for n, e in every) <= max(
        DEFAULT.pattern.fence_margin_m, float(np.hypot(*area.corners_ne_m[0])) + 1.0
    )


@pytest.mark.parametrize("name", ["default", "rotated 30°", "far away"])
def test_the_fence_is_the_area_grown_by_the_margin_joined_with_home(name: str) -> None:
    area = AREAS[name]
    pattern = plan(area)
    margin = DEFAULT.pattern.fence_margin_m
    angles = np.linspace(0, 2 * math.pi, 72, endpoint=False)
    ring = 0.999 * margin * np.column_stack([np.cos(angles), np.sin(angles)])
    grown = np.vstack([np.asarray(c) + ring for c in area.corners_ne_m] + [ring])
    assert inside_convex(pattern.fence_ne_m, grown).all()
    # ... and not much more: every vertex lies within the margin (+2 % polygon slack).
    for n, e in pattern.fence_ne_m:
        nearest = min(area.distance_outside_m(n, e), math.hypot(n, e))
        assert nearest <= margin * 1.02


@pytest.mark.parametrize("name", AREAS)
def test_home_is_the_last_waypoint_and_waypoints_come_every_step(name: str) -> None:
    pattern = plan(AREAS[name])
    wp = pattern.waypoints_ned_m
    assert wp.shape[1] == 3
    np.testing.assert_allclose(wp[-1], [0.0, 0.0, -DEFAULT.pattern.altitude_m], atol=1e-9)
    steps = np.linalg.norm(np.diff(wp[:, :2], axis=0), axis=1)
    # Chords of arcs are a little shorter than the step; only the last one may be shorter.
    assert steps.max() <= DEFAULT.pattern.step_m + 1e-9
    assert np.median(steps) == pytest.approx(DEFAULT.pattern.step_m)
    assert len(wp) == math.ceil(pattern.length_m / DEFAULT.pattern.step_m) + 1


def test_turns_are_arcs_of_the_turn_radius_and_the_path_has_no_kinks() -> None:
    pattern = plan(AREAS["default"])
    arcs = [seg for seg in pattern.path.segments if isinstance(seg, ArcSegment)]
    lines = [seg for seg in pattern.path.segments if isinstance(seg, LineSegment)]
    assert len(arcs) == 2 * (pattern.n_lines - 1) + 1 and len(lines) >= pattern.n_lines
    assert all(a.radius_m == pytest.approx(10.0) for a in arcs[:-1])
    assert arcs[-1].radius_m <= 10.0  # the sharp turn towards home
    # Tangent-continuous: the direction at each junction agrees from both sides.
    for s in pattern.path.starts_m[1:-1]:
        before = pattern.path.eval(s - 1e-7)[1]
        after = pattern.path.eval(s + 1e-7)[1]
        assert np.allclose(before, after, atol=1e-5)


def test_a_sloped_terrain_is_followed_at_the_pattern_altitude() -> None:
    area = AREAS["rotated 30°"]
    terrain = TerrainPlane(alt0_m=HOME_ALT_M, grad_n=0.3, grad_e=-0.2)
    pattern = plan(area, terrain=terrain)
    altitude = DEFAULT.pattern.altitude_m
    points = np.vstack(
        [pattern.waypoints_ned_m, pattern.path.eval_array(np.linspace(0, pattern.length_m, 3000))]
    )
    for n, e, d in points:
        assert d == pytest.approx(terrain.down_m(n, e, HOME_ALT_M) - altitude, abs=1e-9)


def test_coverage_fraction_measures_a_track() -> None:
    area = AREAS["default"]
    pattern = plan(area)
    first_line = pattern.lines_ne_m[0]
    # One line at 35 m from the south edge covers 35 + 50 of the 150 m.
    assert pattern.coverage_fraction(first_line) == pytest.approx(85.0 / 150.0, abs=0.02)
    centre = np.asarray([area.centre_ne_m])
    assert pattern.coverage_fraction(centre) == pytest.approx(math.pi * 50**2 / 45000.0, abs=0.01)
    assert pattern.coverage_fraction(np.zeros((0, 2))) == 0.0
    assert pattern.coverage_fraction(first_line, range_m=200.0) == 1.0


def test_an_area_too_sheared_for_the_spacing_is_refused_with_a_remedy() -> None:
    # 37° corners: the strips' ends on the unjoined side leave points out of range.
    area = parallelogram(shear_m=200.0)
    with pytest.raises(ConfigError) as err:
        plan(area)
    assert err.value.field == "sensor.overlap_m"
    overlap = float(err.value.reason.rsplit("raise sensor.overlap_m to ", 1)[1])
    cfg = config(sensor={"overlap_m": overlap})
    pattern = plan(area, cfg=cfg)
    assert distances(area_grid(area), pattern).max() <= 50.0 + SAMPLING_TOL_M


@pytest.mark.parametrize("radius", [2.0, 10.0, 30.0])
def test_turn_radius_shapes_the_turns_and_keeps_the_coverage(radius: float) -> None:
    area = AREAS["default"]
    pattern = plan(area, cfg=config(pattern={"turn_radius_m": radius}))
    radii = [seg.radius_m for seg in pattern.path.segments if isinstance(seg, ArcSegment)]
    assert max(radii) <= radius + 1e-9
    assert distances(area_grid(area), pattern).max() <= 50.0 + SAMPLING_TOL_M


def flown(pattern: Pattern, cfg: SearchConfig, speed_m_s: float = 5.0) -> float:
    """Coverage of the pattern flown exactly at ``speed_m_s`` with the receiver live."""
    s = np.arange(0.0, pattern.length_m, 0.2)
    ned = pattern.path.eval_array(s)
    track = np.column_stack([s / speed_m_s, ned])
    live = np.ones(len(s), dtype=bool)
    return flown_coverage(pattern.area, FLAT, HOME_ALT_M, track, live, cfg.detection).fraction


def test_coverage_of_a_track_climbing_and_sinking_is_every_point_near_a_live_pass() -> None:
    # A wavering height spreads the track over many height bins, each with its own radius:
    # the coverage is what the definition gives, point by point, however it is computed.
    cfg = MODEL
    area = AREAS["small"]
    pattern = plan(area, cfg=cfg)
    s = np.arange(0.0, pattern.length_m * 0.6, 0.5)
    ned = pattern.path.eval_array(s)
    ned[:, 2] -= 6.0 * np.sin(s / 37.0)  # 4 m to 16 m above the snow
    track = np.column_stack([s / 5.0, ned])
    live = np.arange(len(s)) % 97 > 10  # the receiver drops out now and then
    covered, grid, _, _ = covered_points(area, FLAT, HOME_ALT_M, track, live, cfg.detection)
    use = passing_mask(track) & live
    height = -track[use, 3]
    lo = np.floor(height / 0.5) * 0.5
    radius = np.array([cfg.detection.radius_m(a, a + 0.5) for a in lo])
    d = np.linalg.norm(grid[:, None, :] - track[use][None, :, 1:3], axis=2)
    expected = np.any(d <= radius[None, :], axis=1)
    assert np.array_equal(covered, expected)
    assert 0.2 < covered.mean() < 1.0
    assert np.array_equal(grid, grid_of(area, 2.0)[0])
    cov = flown_coverage(area, FLAT, HOME_ALT_M, track, live, cfg.detection)
    assert flown_fraction(area, FLAT, HOME_ALT_M, track, live, cfg.detection) == cov.fraction
    assert cov.holes


@pytest.mark.parametrize("name", ["default", "rotated 30°", "sheared 60 m", "tall", "small"])
def test_the_default_spacing_leaves_no_point_beyond_the_detection_radius(name: str) -> None:
    area = AREAS[name]
    pattern = plan(area, cfg=MODEL)
    radius = MODEL.coverage_radius_m
    # The model's spacing, narrowed where a sheared corner needs it.
    assert MODEL.line_spacing_m - 15.0 <= pattern.line_spacing_m <= MODEL.line_spacing_m
    assert pattern.line_spacing_m < 2 * radius
    assert distances(area_grid(area), pattern).max() <= radius
    assert flown(pattern, MODEL) == 1.0


def test_the_seed_spacing_leaves_stripes_where_a_deep_burial_could_be_missed() -> None:
    # 80 m between lines at 10 m height: a burial 2.5 m deep, 40 m from both lines, in the
    # worst orientation, is never heard inside the approach range.
    pattern = plan(AREAS["default"])
    assert flown(pattern, DEFAULT) < 0.9


def test_home_midway_between_two_corners_always_starts_at_the_same_one() -> None:
    area = AREAS["default"]  # home (0, 0) is midway between the corners (20, ±150)
    picks = {start_corner(area, (0.0, de)) for de in np.linspace(-0.05, 0.05, 11)}
    assert picks == {0}
    # Clearly nearer another corner, that one.
    assert start_corner(area, (0.0, 40.0)) == 1
