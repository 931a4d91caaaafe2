"""AC_WPNav's S-curve legs (sitl.autopilot.scurve) against analytic cases."""

import math

import numpy as np
import pytest

from sitl.autopilot import scurve

LIM = scurve.NavLimits(
    speed_xy_m_s=10.0,
    speed_up_m_s=2.5,
    speed_down_m_s=1.5,
    accel_xy_m_s2=2.5,
    accel_z_m_s2=1.0,
    jerk_m_s3=1.0,
    radius_m=2.0,
)
"""ArduCopter 4.6.3's defaults (WPNAV_*, ATC_INPUT_TC 0.15 s)."""


def sampled(p: scurve.Profile, n: int = 20001) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, p.duration_s, n)
    return t, np.array([p.at(x) for x in t])


def test_the_snap_is_arducopters() -> None:
    # jerk·π / (2·ATC_INPUT_TC), halved: each jerk pulse rises in 0.3 s
    assert LIM.snap_m_s4 == pytest.approx(math.pi / 0.6, rel=1e-12)


def test_a_long_leg_times_as_the_closed_form() -> None:
    """200 m at 10 m/s: a jerk pulse of 0.3 + 2.2 + 0.3 s reaches 2.5 m/s² (7 m/s gained
    with the pulse back down), 1.2 s at 2.5 m/s² gains the rest; 6.8 s to speed and as long
    to stop, covering 68 m; 132 m at 10 m/s."""
    p = scurve.profile(200.0, 10.0, 2.5, 1.0, LIM.snap_m_s4)
    assert p.speed_m_s == 10.0
    assert p.duration_s == pytest.approx(6.8 + 13.2 + 6.8, abs=1e-9)
    assert p.turn_out_s == pytest.approx(6.8 + 13.2, abs=1e-9)
    assert p.turn_in_s == pytest.approx(2.8 + 1.2, abs=1e-9)


@pytest.mark.parametrize("length", [0.05, 1.0, 5.0, 40.0, 50.0, 200.0, 1000.0])
def test_a_leg_goes_from_rest_to_rest_within_every_limit(length: float) -> None:
    p = scurve.profile(length, 10.0, 2.5, 1.0, LIM.snap_m_s4)
    t, s = sampled(p)
    dt = t[1] - t[0]
    assert s[0].tolist() == [0.0, 0.0, 0.0] and s[-1].tolist() == [length, 0.0, 0.0]
    last = p.segments[-1].end()  # the closed forms themselves end at rest at the length
    assert last == pytest.approx((length, 0.0, 0.0), abs=1e-9 * max(1.0, length))
    assert np.all(np.diff(s[:, 0]) >= -1e-12)  # never backwards
    assert s[:, 1].max() <= 10.0 + 1e-9
    assert np.abs(s[:, 2]).max() <= 2.5 + 1e-9
    # speed and acceleration are the derivatives of distance and speed (no jumps) ...
    np.testing.assert_allclose(np.gradient(s[:, 0], dt), s[:, 1], atol=1e-4)
    np.testing.assert_allclose(np.gradient(s[:, 1], dt), s[:, 2], atol=1e-3)
    jerk = np.gradient(s[:, 2], dt)
    assert np.abs(jerk).max() <= 1.0 + 1e-2  # ... and the jerk stays within WPNAV_JERK
    # a short leg does not reach the speed; a long one cruises at it
    assert (p.speed_m_s == 10.0) == (length >= 68.0)


def test_kinematic_limit_takes_the_binding_axis() -> None:
    assert scurve.kinematic_limit((1.0, 0.0, 0.0), 10.0, 2.5, 1.5) == 10.0
    assert scurve.kinematic_limit((0.0, 0.0, -1.0), 10.0, 2.5, 1.5) == 2.5  # up
    assert scurve.kinematic_limit((0.0, 0.0, 1.0), 10.0, 2.5, 1.5) == 1.5  # down
    shallow = (math.cos(0.1), 0.0, -math.sin(0.1))  # 5.7° up: the horizontal limit binds
    assert scurve.kinematic_limit(shallow, 10.0, 2.5, 1.5) == pytest.approx(10.0 / math.cos(0.1))
    steep = (math.cos(1.0), 0.0, math.sin(1.0))  # 57° down: the descent limit binds
    assert scurve.kinematic_limit(steep, 10.0, 2.5, 1.5) == pytest.approx(1.5 / math.sin(1.0))


def fly(nav: scurve.WaypointNav, seconds: float, dt: float = 0.01, until_reached: bool = False):
    """The targets of a vehicle that follows them exactly."""
    out = []
    p, v, _ = nav.target
    for _ in range(int(seconds / dt)):
        p, v, a = nav.advance(dt, p, v, 1.0)
        out.append((p, v, a, nav.reached))
        if until_reached and nav.reached:
            break
    return out


def test_a_fast_waypoint_is_rounded_within_the_radius_and_reached_at_the_apex() -> None:
    """40 m north, then 30 m east, as the conformance mission's waypoints."""
    wp1, wp2 = (40.0, 0.0, -15.0), (40.0, 30.0, -15.0)
    nav = scurve.WaypointNav(LIM, (0.0, 0.0, -15.0))
    nav.set_destination(wp1, LIM)
    nav.set_next(wp2)
    first = fly(nav, 30.0, until_reached=True)
    k = len(first) - 1
    assert first[k][3]
    pos = np.array([s[0] for s in first[: k + 1]])
    speed = np.array([math.hypot(*s[1][:2]) for s in first[: k + 1]])
    # it never stops at the corner, and passes it within WPNAV_RADIUS, ...
    assert speed[-1] > 1.0
    closest = float(np.min(np.hypot(pos[:, 0] - wp1[0], pos[:, 1] - wp1[1])))
    assert 0.1 < closest < 1.01 * LIM.radius_m  # (checked at the apex's time, a step apart)
    # ... not beyond the corner's lines
    assert pos[:, 0].max() < wp1[0] + LIM.radius_m
    # the next leg picks up where the corner is: no jump in the target
    nav.set_destination(wp2, LIM)
    before = first[k]
    after = nav.advance(0.01, before[0], before[1], 1.0)
    assert math.dist(after[0], before[0]) < 0.2 and math.dist(after[1], before[1]) < 0.05
    rest = fly(nav, 30.0)
    assert rest[-1][3] and math.dist(rest[-1][0], wp2) < 1e-9 and max(map(abs, rest[-1][1])) == 0


def test_a_stop_waypoint_is_reached_at_rest_on_it() -> None:
    nav = scurve.WaypointNav(LIM, (0.0, 0.0, -10.0))
    nav.set_destination((30.0, 0.0, -10.0), LIM)
    steps = fly(nav, 20.0)
    k = next(i for i, s in enumerate(steps) if s[3])
    p, v, _, _ = steps[k]
    assert p == pytest.approx((30.0, 0.0, -10.0)) and v == (0.0, 0.0, 0.0)


def test_the_target_waits_for_a_vehicle_that_is_held_back() -> None:
    """AC_WPNav's track_scalar_dt: a vehicle that cannot follow (here: not moving at all)
    slows the leg's clock, so the target does not run away from it."""
    nav = scurve.WaypointNav(LIM, (0.0, 0.0, -10.0))
    nav.set_destination((200.0, 0.0, -10.0), LIM)
    held = (0.0, 0.0, -10.0)
    for _ in range(3000):  # 30 s
        p, _, _ = nav.advance(0.01, held, (0.0, 0.0, 0.0), 1.0)
    free = scurve.profile(200.0, 10.0, 2.5, 1.0, LIM.snap_m_s4).at(30.0)[0]
    assert free == 200.0 and p[0] < 5.0
