"""The SITL's acceptance flight over real UDP: `python -m sitl` and a pymavlink ground station.

Each criterion is its own test on its own SITL process (``--speedup 10``); one test flies the
whole sequence and measures the simulated-to-wall time ratio; one compares a flight at
``--speedup 10`` with the same flight at ``--speedup 1`` on the simulation clock.
"""

import math
import time
from dataclasses import dataclass, field

import pytest

from tests.e2e.conftest import REALISTIC_WORLD, Connected, Launch
from tests.e2e.mavclient import GroundStation, mavlink

POS_MASK = 3576
VEL_MASK = 3527
TIMEOUT_TEXT = "Guided: setpoint timeout, braking"


# --- the steps, shared by the single-criterion tests and the whole flight ---------------------


def fly_to(gs: GroundStation, target: tuple[float, float, float], sim_timeout_s: float) -> float:
    """Send one position setpoint (mask 3576); the sim time until within 1 m and at rest."""
    gs.position_target(POS_MASK, pos=target)
    return gs.until(
        lambda g: math.dist(g.local_ned(), target) < 1.0 and g.speed() < 0.1, sim_timeout_s
    )


def follow_velocity(
    gs: GroundStation, vel: tuple[float, float, float], sim_timeout_s: float, hold_s: float
) -> float:
    """Stream a velocity setpoint (mask 3527) with every position report (10 Hz).

    Returns the sim time until the velocity is within 0.3 m/s; then checks that it stays
    there for ``hold_s`` more while the stream continues.
    """

    def stream(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        if m.get_type() == "LOCAL_POSITION_NED":
            g.position_target(VEL_MASK, vel=vel)

    def error(g: GroundStation) -> float:
        m = g.latest["LOCAL_POSITION_NED"]
        return math.dist((m.vx, m.vy, m.vz), vel)

    t = gs.until(lambda g: error(g) < 0.3, sim_timeout_s, stream)
    worst = 0.0

    def watch(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        nonlocal worst
        stream(g, m)
        if m.get_type() == "LOCAL_POSITION_NED":
            worst = max(worst, error(g))

    gs.sim_wait(hold_s, watch)
    assert worst < 0.3, f"velocity error {worst:.2f} m/s while streaming"
    return t


def brake_and_hold(gs: GroundStation, since: int) -> tuple[float, float]:
    """After the stream stops: the sim time to stop, and the drift over the next 5 sim s."""
    gs.wait_statustext(TIMEOUT_TEXT, since=since)
    t_stop = gs.until(lambda g: g.speed() < 0.1, 10.0)
    held = gs.local_ned()
    fastest = 0.0

    def watch(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        nonlocal fastest
        if m.get_type() == "LOCAL_POSITION_NED":
            fastest = max(fastest, g.speed())

    gs.sim_wait(5.0, watch)
    assert fastest < 0.15, f"moving at {fastest:.2f} m/s while holding"
    return t_stop, math.dist(gs.local_ned(), held)


def land(gs: GroundStation) -> float:
    """LAND; the sim time until disarmed, then the landed state must be ON_GROUND."""
    assert gs.set_mode(9) == mavlink.MAV_RESULT_ACCEPTED
    t = gs.until(lambda g: not g.armed, 60.0)
    state = gs.wait_type("EXTENDED_SYS_STATE", timeout_s=10.0)
    assert state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert abs(gs.local_ned()[2]) < 0.5
    return t


# --- one criterion per test -------------------------------------------------------------------


@pytest.mark.parametrize("sysid", [1, 42])
def test_heartbeat_is_an_arducopter_quadrotor(launch: Launch, sysid: int) -> None:
    c = launch(extra=("--sysid", str(sysid)), fix=False)
    hb = c.gs.vehicle_heartbeat()
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (sysid, 1)
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == 0  # STABILIZE on the ground
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    # The ARVA receiver is a separate component of the same system, not a second vehicle.
    arva = c.gs.wait_type("HEARTBEAT", lambda m: m.get_srcComponent() == 158)
    assert arva.get_srcSystem() == sysid
    assert arva.autopilot == mavlink.MAV_AUTOPILOT_INVALID


@pytest.mark.parametrize("alt_m", [10.0, 4.0])
def test_guided_arm_and_takeoff(vehicle: Connected, alt_m: float) -> None:
    gs = vehicle.gs
    assert gs.set_mode(4) == mavlink.MAV_RESULT_ACCEPTED
    hb = gs.wait_type("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == 4)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    assert gs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    gs.until(lambda g: g.armed, 3.0)
    assert gs.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10) == 0
    t0 = gs.sim_s
    assert gs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0
    gs.until(lambda g: abs(-g.local_ned()[2] - alt_m) < 0.5, 20.0)
    assert gs.sim_s - t0 <= 20.0
    # And it stays there.
    gs.sim_wait(3.0)
    assert abs(-gs.local_ned()[2] - alt_m) < 0.5
    assert gs.mode == 4 and gs.armed


@pytest.mark.parametrize(
    "target",
    [(30.0, 0.0, -10.0), (0.0, 30.0, -10.0), (-21.2, -21.2, -10.0), (24.0, -18.0, -16.0)],
)
def test_position_setpoint_reached_and_at_rest(
    flying: Connected, target: tuple[float, float, float]
) -> None:
    """Reached (within 1 m and at rest for a moment) within 25 s, and at rest there 5 s later.

    The moment of rest is the overshoot's turn: the velocity integrator still holds the
    cruise's drag, and unwinds as the vehicle comes back. ArduCopter 4.6.3's SITL on the same
    30 m step (bench_conformance's position_step, 4 runs): 0.14–0.16 m/s 2 s after that moment,
    0.04 m/s and 0.07 m off 5 s after; the bundled SITL: 0.17 m/s, then 0.035 m/s and 0.06 m.
    """
    gs = flying.gs
    assert fly_to(gs, target, 25.0) <= 25.0
    gs.sim_wait(5.0)
    assert math.dist(gs.local_ned(), target) < 1.0
    assert gs.speed() < 0.1


@pytest.mark.parametrize("vel", [(0.0, 3.0, 0.0), (-2.0, -2.0, 0.0), (1.0, 0.0, -0.5)])
def test_velocity_setpoint_followed_then_brake_and_hold(
    flying: Connected, vel: tuple[float, float, float]
) -> None:
    gs = flying.gs
    since = len(gs.statustexts)
    assert follow_velocity(gs, vel, 10.0, hold_s=3.0) <= 10.0
    assert TIMEOUT_TEXT not in gs.statustexts[since:]  # a streamed target never times out
    # The stream stops: after GUID_TIMEOUT (3 sim s) it brakes and holds.
    t_stop, drift = brake_and_hold(gs, since)
    assert t_stop < 6.0
    assert drift < 0.3
    assert gs.mode == 4 and gs.armed


def test_mask_3523_flies_the_velocity_and_not_to_the_z(flying: Connected) -> None:
    """x and y ignored but z given: ArduCopter counts the position triplet as ignored (any bit)
    and flies the velocity; the vehicle must not climb to the z of the message."""
    gs = flying.gs
    z0 = gs.local_ned()[2]

    def stream(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        if m.get_type() == "LOCAL_POSITION_NED":
            g.position_target(3523, pos=(0.0, 0.0, -40.0), vel=(2.0, 0.0, 0.0))

    gs.sim_wait(6.0, stream)
    m = gs.latest["LOCAL_POSITION_NED"]
    assert abs(m.vx - 2.0) < 0.3
    assert abs(m.z - z0) < 0.5  # not on its way to 40 m


def test_a_rejected_setpoint_stops_the_vehicle(flying: Connected) -> None:
    """ArduCopter stops (``mode_guided.init``) on a message it cannot use, rather than flying
    on along the last target until the setpoint timeout."""
    gs = flying.gs
    assert follow_velocity(gs, (3.0, 0.0, 0.0), 10.0, hold_s=1.0) <= 10.0
    since = len(gs.statustexts)
    gs.position_target(VEL_MASK, vel=(math.nan, 0.0, 0.0))
    # Well before GUID_TIMEOUT (3 s) would brake it: it stops from 3 m/s at once.
    t = gs.until(lambda g: g.speed() < 0.2, 2.9)
    assert t < 2.9
    assert any("rejected" in text for text in gs.statustexts[since:])
    assert TIMEOUT_TEXT not in gs.statustexts[since:]
    assert gs.mode == 4 and gs.armed


def test_land_ends_disarmed_on_the_ground(flying: Connected) -> None:
    gs = flying.gs
    t = land(flying.gs)
    assert t < 30.0  # from 10 m, below LAND_ALT_LOW: 0.5 m/s (LAND_SPEED), about 21 s
    assert "Land complete" in gs.statustexts


# --- the whole flight, and its pace -----------------------------------------------------------


def test_in_the_realistic_world_the_hover_wanders_with_the_wind_and_the_estimate(
    launch: Launch,
) -> None:
    """3 m/s of wind with 1 m/s gusts, the GNSS wandering 0.8 m: the hover the vehicle reports
    moves (the still-air bounds above do not hold) but stays within a metre of its target,
    and GPS_RAW_INT says how good its fix is."""
    gs = launch(world=REALISTIC_WORLD).gs
    assert gs.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10) == 0
    gs.take_off(10.0)
    gs.sim_wait(3.0)
    held = gs.local_ned()
    fastest, farthest = 0.0, 0.0

    def watch(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        nonlocal fastest, farthest
        if m.get_type() == "LOCAL_POSITION_NED":
            fastest = max(fastest, g.speed())
            farthest = max(farthest, math.dist(g.local_ned(), held))

    gs.sim_wait(20.0, watch)
    assert 0.05 < fastest < 1.5 and farthest < 1.0
    raw = gs.wait_type("GPS_RAW_INT")
    assert (raw.h_acc, raw.v_acc) == (800, 1500)


def test_acceptance_flight_and_sim_wall_ratio(vehicle: Connected) -> None:
    """The whole acceptance sequence on one vehicle, timed on both clocks."""
    gs = vehicle.gs
    assert gs.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10) == 0
    gs.wait_type("LOCAL_POSITION_NED")
    wall0, sim0 = time.monotonic(), gs.sim_s
    assert gs.take_off(10.0) <= 20.0
    assert fly_to(gs, (30.0, 0.0, -10.0), 25.0) <= 25.0
    since = len(gs.statustexts)
    # From 30 m north, 3 m/s east.
    assert follow_velocity(gs, (0.0, 3.0, 0.0), 10.0, hold_s=2.0) <= 10.0
    _, drift = brake_and_hold(gs, since)
    assert drift < 0.3
    land(gs)
    sim, wall = gs.sim_s - sim0, time.monotonic() - wall0
    ratio = sim / wall
    assert sim > 40.0
    assert ratio >= 7.0, f"{sim:.1f} sim s in {wall:.1f} wall s: {ratio:.1f}x"


# --- --speedup 10 flies like --speedup 1 ------------------------------------------------------


@dataclass
class Trace:
    """What the vehicle did on the simulation clock (s, local NED m)."""

    positions: list[tuple[float, float, float, float]] = field(default_factory=list)
    targets: list[tuple[float, float, float, float]] = field(default_factory=list)

    def record(self, gs: GroundStation, m: mavlink.MAVLink_message) -> None:
        if m.get_srcComponent() != 1:
            return
        if m.get_type() == "LOCAL_POSITION_NED":
            self.positions.append((m.time_boot_ms / 1000.0, m.x, m.y, m.z))
        elif m.get_type() == "POSITION_TARGET_LOCAL_NED":
            self.targets.append((m.time_boot_ms / 1000.0, m.x, m.y, m.z))

    def first_target(self, cond) -> float:
        return next(t for t, *p in self.targets if cond(p))

    def first_position(self, cond, after: float) -> float:
        return next(t for t, *p in self.positions if t >= after and cond(p))


GOAL = (20.0, 0.0, -5.0)


def scripted_flight(c: Connected) -> dict[str, float]:
    """Take off to 5 m; once at rest there, a position setpoint 20 m north; 8 sim s of that.

    Every measurement is taken from the moment the vehicle reports the new target in use
    (POSITION_TARGET_LOCAL_NED, sent every I/O frame), so a command that arrives one frame
    later at one speed than at the other shifts nothing. The goal is sent only once the
    vehicle hovers: sent during the climb, it met the vehicle in a state that depended on when
    the wall clock let it arrive (and the comparison failed on a loaded machine).
    """
    gs = c.gs
    trace = Trace()
    for msg_id in (
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    ):
        assert gs.set_interval(msg_id, 50) == 0
    assert gs.set_mode(4) == 0
    assert gs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    assert gs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0) == 0
    gs.until(lambda g: abs(-g.local_ned()[2] - 5.0) < 0.05 and g.speed() < 0.05, 30.0, trace.record)
    gs.position_target(POS_MASK, pos=GOAL)
    gs.until(lambda g: bool(trace.targets) and trace.targets[-1][1] > 19.0, 2.0, trace.record)
    gs.sim_wait(8.0, trace.record)

    t_up = trace.first_target(lambda p: p[2] < -4.0)
    t_goal = trace.first_target(lambda p: p[0] > 19.0)
    after = [(t, *p) for t, *p in trace.positions if t >= t_goal]
    at_8s = min(after, key=lambda r: abs(r[0] - (t_goal + 7.5)))
    return {
        "climb_to_4m_s": trace.first_position(lambda p: -p[2] >= 4.0, t_up) - t_up,
        "reach_s": trace.first_position(lambda p: math.dist(p, GOAL) < 0.5, t_goal) - t_goal,
        "overshoot_m": max(p[0] for _, *p in after) - GOAL[0],
        "north_7_5s": at_8s[1],
        "east_7_5s": at_8s[2],
        "down_7_5s": at_8s[3],
    }


def test_speedup_10_flies_the_same_flight_as_speedup_1(launch: Launch) -> None:
    fast = scripted_flight(launch(speedup=10.0))
    real_time = scripted_flight(launch(speedup=1.0))
    # One 20 ms frame of difference in the measured instants at most; positions within
    # what a frame's shift against the (seeded, sim-clock) GPS error can change.
    for key in ("climb_to_4m_s", "reach_s"):
        assert fast[key] == pytest.approx(real_time[key], abs=0.021), key
    for key in ("overshoot_m", "north_7_5s", "east_7_5s", "down_7_5s"):
        assert fast[key] == pytest.approx(real_time[key], abs=0.02), key
    assert fast["reach_s"] < 8.0
    # ArduCopter 4.6.3's SITL overshoots a 30 m position step by 0.60 m (bench_conformance);
    # the bundled SITL this 20 m one by 0.56 m, its 30 m one by 0.75 m.
    assert 0.0 <= fast["overshoot_m"] < 0.9
