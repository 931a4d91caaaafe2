"""TOPPRA timing and the Ruckig setpoint stream: limits everywhere, continuity, tracking."""

import math
import pathlib
import subprocess
import sys
from collections.abc import Iterable
from typing import Any

import numpy as np
import pytest
import ruckig

from avalanche import Parallelogram, TerrainPlane
from companion.config import Limits, SearchConfig, parse_search_config
from companion.coverage import LineSegment, Pattern, plan_pattern
from companion.errors import TrajectoryError
from companion.trajectory import (
    TOPPRA_ACCEL_SHARE,
    TOPPRA_SPEED_SHARE,
    PathTrajectory,
    SetpointGenerator,
    State,
    plan_trajectory,
)

HOME_ALT_M = 2600.0
DEFAULT_CORNERS = [[20.0, -150.0], [20.0, 150.0], [170.0, 150.0], [170.0, -150.0]]
REL_TOL = 1e-6
REPO = pathlib.Path(__file__).resolve().parents[2]


def make_config(limits: dict[str, float] | None = None) -> SearchConfig:
    data: dict[str, object] = {"area": {"corners_ne_m": DEFAULT_CORNERS}}
    if limits:
        data["limits"] = limits
    return parse_search_config(data)


CONFIG = make_config()
LIMITS = CONFIG.limits
PERIOD = CONFIG.setpoint_period_s


def make_pattern(
    corners: list[list[float]] = DEFAULT_CORNERS,
    terrain: TerrainPlane | None = None,
    config: SearchConfig = CONFIG,
) -> Pattern:
    return plan_pattern(
        Parallelogram.from_corners(corners),
        terrain or TerrainPlane.flat(HOME_ALT_M),
        HOME_ALT_M,
        (0.0, 0.0),
        config,
    )


def rotated(deg: float, shear_m: float = 0.0) -> list[list[float]]:
    th = math.radians(deg)
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    base = np.array([[0, 0], [0, 300], [150, 300 + shear_m], [150, shear_m]], dtype=float)
    return (base @ rot.T + np.array([20.0, -150.0])).tolist()


@pytest.fixture(scope="module")
def pattern() -> Pattern:
    return make_pattern()


@pytest.fixture(scope="module")
def traj(pattern: Pattern) -> PathTrajectory:
    return plan_trajectory(pattern, LIMITS)


def vec3(values: Iterable[Any]) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def arrays(states: list[State]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.array([s.pos_ned_m for s in states])
    v = np.array([s.vel_ned_m_s for s in states])
    a = np.array([s.acc_ned_m_s2 for s in states])
    return p, v, a


def assert_within_limits(
    states: list[State], limits: Limits = LIMITS, period: float | None = PERIOD
) -> None:
    """Every limit a user would check on the stream (``period``: also jerk and continuity)."""
    p, v, a = arrays(states)
    ok = 1.0 + REL_TOL
    assert np.hypot(v[:, 0], v[:, 1]).max() <= limits.speed_m_s * ok
    assert v[:, 2].max() <= limits.descent_m_s * ok  # down is positive
    assert (-v[:, 2]).max() <= limits.climb_m_s * ok
    assert np.hypot(a[:, 0], a[:, 1]).max() <= limits.accel_m_s2 * ok
    assert np.abs(a[:, 2]).max() <= limits.vertical_accel_m_s2 * ok
    if period is None:
        return
    jerk = np.diff(a, axis=0) / period
    assert np.hypot(jerk[:, 0], jerk[:, 1]).max() <= limits.jerk_m_s3 * ok
    assert np.abs(jerk[:, 2]).max() <= limits.vertical_jerk_m_s3 * ok
    # Never a jump: each step at most the speed limit for one period.
    dp = np.diff(p, axis=0)
    assert np.hypot(dp[:, 0], dp[:, 1]).max() <= limits.speed_m_s * period * ok + 1e-9
    vertical = max(limits.climb_m_s, limits.descent_m_s)
    assert np.abs(dp[:, 2]).max() <= vertical * period * ok + 1e-9


def toppra_samples(traj: PathTrajectory, dt: float = 0.01) -> list[State]:
    return [traj.state_at(t) for t in np.arange(0.0, traj.duration_s + dt, dt)]


# ---------------------------------------------------------------------------------------------
# TOPPRA


@pytest.mark.parametrize(
    ("name", "corners", "terrain"),
    [
        ("default", DEFAULT_CORNERS, None),
        ("rotated 30°", rotated(30.0), None),
        ("sheared", rotated(-20.0, 80.0), None),
        ("sloped", DEFAULT_CORNERS, TerrainPlane(HOME_ALT_M, grad_n=0.2, grad_e=0.1)),
    ],
)
def test_toppra_samples_respect_the_limits(
    name: str, corners: list[list[float]], terrain: TerrainPlane | None
) -> None:
    traj = plan_trajectory(make_pattern(corners, terrain), LIMITS)
    samples = toppra_samples(traj)
    assert_within_limits(samples, period=None)
    # Per axis of the planning frame TOPPRA keeps its share of the box (module doc), between
    # its grid points too, up to the arcs' discretisation (< 1 %).
    _, v, a = arrays(samples)
    c, s = math.cos(traj.frame_yaw_rad), math.sin(traj.frame_yaw_rad)
    rot = np.array([[c, s], [-s, c]])
    v_frame, a_frame = v[:, :2] @ rot.T, a[:, :2] @ rot.T
    assert np.abs(v_frame).max() <= TOPPRA_SPEED_SHARE * LIMITS.speed_m_s / math.sqrt(2) * 1.01
    assert np.abs(a_frame).max() <= TOPPRA_ACCEL_SHARE * LIMITS.accel_m_s2 / math.sqrt(2) * 1.01
    start, end = traj.state_at(0.0), traj.state_at(traj.duration_s)
    assert start.vel_ned_m_s == end.vel_ned_m_s == (0.0, 0.0, 0.0)
    assert end.pos_ned_m == pytest.approx(traj.path.eval(traj.length_m)[0])


@pytest.mark.parametrize(
    ("corners", "terrain"),
    [
        (DEFAULT_CORNERS, None),
        (rotated(30.0), None),
        (rotated(-20.0, 80.0), None),
        (DEFAULT_CORNERS, TerrainPlane(HOME_ALT_M, grad_n=0.2, grad_e=0.1)),
        (DEFAULT_CORNERS, TerrainPlane(HOME_ALT_M, grad_n=0.8)),
    ],
)
def test_toppra_leaves_out_the_cruise_of_the_lines_and_times_the_path_the_same(
    corners: list[list[float]], terrain: TerrainPlane | None
) -> None:
    pattern = make_pattern(corners, terrain)
    fast = plan_trajectory(pattern, LIMITS)
    full = plan_trajectory(pattern, LIMITS, skip_cruise=False)
    assert fast.solved_points < 0.7 * full.solved_points
    # The same numbers, to the last bit: a faster plan changes no flight.
    assert fast.grid_s_m == full.grid_s_m
    assert fast.grid_sd_m_s == full.grid_sd_m_s
    assert fast.grid_t_s == full.grid_t_s


def test_toppra_on_a_slope_is_limited_by_the_climb_and_descent_rates() -> None:
    # A 39° slope up to the north: the joins climb it, the leg home descends it, both limited
    # by the vertical speeds (at TOPPRA's share of them) rather than the horizontal one.
    terrain = TerrainPlane(HOME_ALT_M, grad_n=0.8)
    traj = plan_trajectory(make_pattern(terrain=terrain), LIMITS)
    _, v, _ = arrays(toppra_samples(traj))
    assert v[:, 2].max() == pytest.approx(TOPPRA_SPEED_SHARE * LIMITS.descent_m_s, rel=0.02)
    assert (-v[:, 2]).max() == pytest.approx(TOPPRA_SPEED_SHARE * LIMITS.climb_m_s, rel=0.02)


def test_toppra_follows_the_exact_geometry(traj: PathTrajectory, pattern: Pattern) -> None:
    for t in np.linspace(0.0, traj.duration_s, 500):
        s, sd, _ = traj.arc_length_at(float(t))
        state = traj.state_at(float(t))
        assert state.pos_ned_m == pytest.approx(pattern.path.eval(s)[0], abs=1e-9)
        assert math.hypot(*state.vel_ned_m_s[:2]) == pytest.approx(sd, abs=1e-9)
        assert traj.time_at(s) == pytest.approx(float(t), abs=1e-6)
    assert traj.length_m == pytest.approx(pattern.length_m)


def test_toppra_flies_the_lines_at_nearly_full_speed(traj: PathTrajectory) -> None:
    speeds = [math.hypot(*s.vel_ned_m_s[:2]) for s in toppra_samples(traj, 0.1)]
    assert max(speeds) == pytest.approx(TOPPRA_SPEED_SHARE * LIMITS.speed_m_s, rel=1e-3)
    lower_bound = traj.length_m / LIMITS.speed_m_s
    assert lower_bound < traj.duration_s < 1.4 * lower_bound


# ---------------------------------------------------------------------------------------------
# Ruckig: the whole mission's stream


def fly_pattern(traj: PathTrajectory, start: State) -> tuple[SetpointGenerator, list[State]]:
    gen = SetpointGenerator(LIMITS, PERIOD, start, traj.frame_yaw_rad)
    gen.start_following(traj)
    states = [gen.state]
    for _ in range(int(3 * traj.duration_s / PERIOD)):
        states.append(gen.follow())
        if gen.finished:
            break
    return gen, states


def test_the_stream_over_the_default_pattern_respects_every_limit(traj: PathTrajectory) -> None:
    gen, states = fly_pattern(traj, State((0.0, 0.0, -10.0)))
    assert gen.finished
    assert_within_limits(states)
    end = states[-1]
    assert end.pos_ned_m == pytest.approx((0.0, 0.0, -10.0), abs=1e-6)
    assert end.vel_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    # Taking off at home and flying to the first line costs little over the pattern itself.
    assert len(states) * PERIOD < traj.duration_s + 60.0


def test_tracking_error_on_the_lines_is_small(traj: PathTrajectory) -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, traj.state_at(0.0), traj.frame_yaw_rad)
    gen.start_following(traj)
    errors, arc = [], []
    while not gen.finished:
        state = gen.follow()
        ref = traj.state_at(gen.path_time_s)
        errors.append(math.dist(state.pos_ned_m, ref.pos_ned_m))
        arc.append(traj.arc_length_at(gen.path_time_s)[0])
    errors_a, arc_a = np.array(errors), np.array(arc)
    steady = np.zeros(arc_a.shape, dtype=bool)
    path = traj.path
    for i, seg in enumerate(path.segments):
        if isinstance(seg, LineSegment) and seg.length_m > 60.0:
            # 30 m after a turn or the start, the follower has caught up.
            steady |= (arc_a > path.starts_m[i] + 30.0) & (arc_a < path.starts_m[i + 1] - 10.0)
    assert steady.sum() > 1000
    assert errors_a[steady].max() < 0.1
    # In the turns it cuts inside by less than a metre.
    assert errors_a.max() < 1.0


def test_the_stream_respects_the_limits_in_any_direction_of_the_lines() -> None:
    for corners in (rotated(30.0), rotated(-75.0, 60.0)):
        traj = plan_trajectory(make_pattern(corners), LIMITS)
        gen, states = fly_pattern(traj, traj.state_at(0.0))
        assert gen.finished
        assert_within_limits(states)


# ---------------------------------------------------------------------------------------------
# Ruckig: switching between the three wishes


def random_mission(traj: PathTrajectory, seed: int) -> list[State]:
    """follow → flux following (random wanted velocities, some beyond the limits) → rejoin the
    path where it was left → follow → home, each phase of random length."""
    rng = np.random.default_rng(seed)
    gen = SetpointGenerator(LIMITS, PERIOD, State((0.0, 0.0, -10.0)), traj.frame_yaw_rad)
    gen.start_following(traj, 0.0)
    states = [gen.state]
    for _ in range(int(rng.integers(100, 2500))):
        states.append(gen.follow())
    left_at = gen.path_time_s
    for _ in range(int(rng.integers(3, 20))):  # a new wanted velocity about every second
        wanted = vec3(rng.uniform(-8.0, 8.0, 3))
        for _ in range(int(rng.integers(1, 50))):
            states.append(gen.track_velocity(wanted))
    rejoin = traj.state_at(left_at)
    for _ in range(5000):
        states.append(gen.goto(rejoin))
        if gen.finished:
            break
    assert gen.finished
    assert states[-1].pos_ned_m == pytest.approx(rejoin.pos_ned_m, abs=0.2)
    gen.start_following(traj, left_at)
    for _ in range(int(rng.integers(1, 1500))):
        states.append(gen.follow())
    home = State((0.0, 0.0, -10.0))
    for _ in range(10000):
        states.append(gen.goto(home))
        if gen.finished:
            break
    assert gen.finished
    return states


@pytest.mark.parametrize("seed", range(6))
def test_switching_wishes_never_jumps_nor_breaks_a_limit(traj: PathTrajectory, seed: int) -> None:
    states = random_mission(traj, seed)
    assert_within_limits(states)
    assert states[-1].pos_ned_m == pytest.approx((0.0, 0.0, -10.0), abs=1e-6)
    assert states[-1].vel_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert states[-1].acc_ned_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_switching_at_any_tick_never_breaks_a_limit(traj: PathTrajectory, seed: int) -> None:
    """A new wish at random ticks, sometimes every tick: random targets moving or at rest,
    random velocities, rejoining the trajectory anywhere."""
    rng = np.random.default_rng(100 + seed)
    gen = SetpointGenerator(LIMITS, PERIOD, State((5.0, -3.0, -10.0)), traj.frame_yaw_rad)
    gen.start_following(traj)
    states = [gen.state]
    kind, target, wanted = "follow", State((0.0, 0.0, 0.0)), (0.0, 0.0, 0.0)
    for _ in range(4000):
        if rng.random() < 0.08:
            kind = str(rng.choice(["follow", "goto", "velocity"]))
            if kind == "follow":
                gen.start_following(traj, float(rng.uniform(0.0, traj.duration_s)))
            elif kind == "goto":
                pos = vec3([*rng.uniform(-50.0, 200.0, 2), rng.uniform(-30.0, -2.0)])
                vel = vec3(rng.uniform(-6.0, 6.0, 3)) if rng.random() < 0.5 else (0.0, 0.0, 0.0)
                target = State(pos, vel)
            else:
                wanted = vec3(rng.uniform(-10.0, 10.0, 3))
        if kind == "follow":
            states.append(gen.follow())
        elif kind == "goto":
            states.append(gen.goto(target))
        else:
            states.append(gen.track_velocity(wanted))
    assert_within_limits(states)


def test_follow_after_another_wish_rejoins_where_the_pattern_was_left(
    traj: PathTrajectory,
) -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, traj.state_at(0.0), traj.frame_yaw_rad)
    gen.start_following(traj)
    states = [gen.state] + [gen.follow() for _ in range(900)]
    left_at = gen.path_time_s
    states += [gen.track_velocity((1.0, -1.5, -0.5)) for _ in range(200)]
    states.append(gen.follow())
    assert gen.joining and gen.path_time_s == left_at
    while gen.joining:
        states.append(gen.follow())
        assert len(states) < 3000
    rejoined = traj.state_at(left_at)
    assert math.dist(states[-1].pos_ned_m, rejoined.pos_ned_m) <= LIMITS.speed_m_s * PERIOD
    states += [gen.follow() for _ in range(300)]
    assert math.dist(states[-1].pos_ned_m, traj.state_at(gen.path_time_s).pos_ned_m) < 0.1
    assert_within_limits(states)


def test_goto_arrives_at_rest_and_says_so() -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, State((0.0, 0.0, -10.0)))
    target = State((40.0, -25.0, -18.0))
    states = [gen.state]
    while not gen.finished:
        states.append(gen.goto(target))
        assert len(states) < 2000
    assert states[-1].pos_ned_m == pytest.approx(target.pos_ned_m, abs=1e-9)
    assert states[-1].vel_ned_m_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    for _ in range(50):  # holding there
        states.append(gen.goto(target))
    assert states[-1].pos_ned_m == pytest.approx(target.pos_ned_m, abs=1e-9)
    assert_within_limits(states)


@pytest.mark.parametrize(
    ("wanted", "frame_yaw_rad", "expected"),
    [
        # Along a diagonal of the frame (the pattern's lines): the full speed, direction kept.
        ((100.0, 0.0, 0.0), math.pi / 4, (5.0, 0.0, 0.0)),
        ((-30.0, 40.0, 0.0), math.atan2(40.0, -30.0) - math.pi / 4, (-3.0, 4.0, 0.0)),
        # Along an axis of the frame the box allows speed/√2.
        ((0.0, 100.0, 0.0), 0.0, (0.0, 5.0 / math.sqrt(2.0), 0.0)),
        ((1.0, 2.0, 0.0), 0.3, (1.0, 2.0, 0.0)),
        ((0.0, 0.0, -9.0), 0.3, (0.0, 0.0, -2.5)),  # climbing: at most climb_m_s
        ((0.0, 0.0, 9.0), 0.3, (0.0, 0.0, 1.5)),  # descending: at most descent_m_s
    ],
)
def test_track_velocity_reaches_the_wanted_velocity_clipped_to_the_limits(
    wanted: tuple[float, float, float],
    frame_yaw_rad: float,
    expected: tuple[float, float, float],
) -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, State((0.0, 0.0, -10.0)), frame_yaw_rad)
    states = [gen.state]
    for _ in range(400):
        states.append(gen.track_velocity(wanted))
    assert gen.finished
    assert states[-1].vel_ned_m_s == pytest.approx(expected, abs=1e-6)
    assert_within_limits(states)


@pytest.mark.parametrize("frame_yaw_rad", [0.0, 0.3, 1.0, -2.0])
def test_track_velocity_beyond_the_limits_keeps_the_direction(frame_yaw_rad: float) -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, State((0.0, 0.0, -10.0)), frame_yaw_rad)
    for heading in np.linspace(0.0, 2.0 * math.pi, 13):
        wanted = (20.0 * math.cos(heading), 20.0 * math.sin(heading), 0.0)
        for _ in range(250):
            state = gen.track_velocity(wanted)
        vn, ve, _ = state.vel_ned_m_s
        speed = math.hypot(vn, ve)
        assert LIMITS.speed_m_s / math.sqrt(2.0) * (1 - 1e-6) <= speed <= LIMITS.speed_m_s
        # Same direction: no cross component, positive along.
        assert abs(vn * wanted[1] - ve * wanted[0]) <= 1e-6 * 20.0 * speed
        assert vn * wanted[0] + ve * wanted[1] > 0.0


def test_a_start_state_beyond_the_limits_is_clipped_into_them() -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, State((0.0, 0.0, 0.0), (20.0, 0.0, 5.0), (9.0, 0, 0)))
    states = [gen.state] + [gen.goto(State((10.0, 0.0, 0.0))) for _ in range(300)]
    assert_within_limits(states)


def test_follow_without_a_trajectory_is_an_error() -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, State((0.0, 0.0, 0.0)))
    with pytest.raises(TrajectoryError, match="start_following"):
        gen.follow()


class _FailingOtg:
    """Stands in for Ruckig: fails ``failures`` times, then delegates."""

    def __init__(self, real: ruckig.Ruckig, failures: int) -> None:
        self.real, self.failures, self.calls = real, failures, 0

    def update(self, inp: ruckig.InputParameter, out: ruckig.OutputParameter) -> ruckig.Result:
        self.calls += 1
        if self.calls <= self.failures:
            raise ruckig.RuckigError("[ruckig] error in step 2 in dof: 1 for t sync")
        return self.real.update(inp, out)


def test_a_rare_ruckig_synchronisation_failure_is_recovered() -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, State((0.0, 0.0, -10.0)))
    gen._otg = _FailingOtg(gen._otg, failures=1)
    states = [gen.state] + [gen.goto(State((30.0, 0.0, -10.0))) for _ in range(400)]
    assert states[-1].pos_ned_m == pytest.approx((30.0, 0.0, -10.0))
    assert_within_limits(states)


def test_a_persistent_ruckig_error_raises_trajectory_error() -> None:
    gen = SetpointGenerator(LIMITS, PERIOD, State((0.0, 0.0, -10.0)))
    gen._otg = _FailingOtg(gen._otg, failures=10**9)
    with pytest.raises(TrajectoryError, match="Ruckig failed"):
        gen.goto(State((30.0, 0.0, -10.0)))


@pytest.mark.parametrize(
    "limits",
    [
        {"speed_m_s": 12.0, "accel_m_s2": 3.0, "jerk_m_s3": 6.0},
        {"speed_m_s": 2.0, "accel_m_s2": 0.5, "jerk_m_s3": 1.0, "climb_m_s": 1.0},
    ],
)
def test_other_vehicles_limits_hold_too(limits: dict[str, float]) -> None:
    config = make_config(limits | {"descent_m_s": 1.0})
    traj = plan_trajectory(make_pattern(rotated(15.0), config=config), config.limits)
    gen = SetpointGenerator(config.limits, PERIOD, traj.state_at(0.0), traj.frame_yaw_rad)
    gen.start_following(traj)
    states = [gen.state]
    while not gen.finished:
        states.append(gen.follow())
        assert len(states) < 3 * traj.duration_s / PERIOD
    assert_within_limits(states, config.limits)


def test_the_flights_imports_leave_matplotlib_to_the_report() -> None:
    """TOPPRA imports pyplot for plots the companion never draws (a second of each start); the
    flight's modules load without matplotlib at all, TOPPRA still times a path, and the report's
    figure then gets the real pyplot."""
    script = (
        "import sys\n"
        "import companion.runner\n"
        "assert 'matplotlib' not in sys.modules, 'matplotlib'\n"
        "assert 'matplotlib.pyplot' not in sys.modules, 'pyplot'\n"
        "from tests.companion.test_trajectory import LIMITS, make_pattern\n"
        "from companion.trajectory import plan_trajectory\n"
        "assert plan_trajectory(make_pattern(), LIMITS).duration_s > 0\n"
        "import matplotlib.pyplot as plt\n"
        "assert hasattr(plt, 'subplots') and plt.__file__.endswith('pyplot.py')\n"
        "import toppra.algorithm.algorithm as a\n"
        "assert a.plt.figure is plt.figure\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
