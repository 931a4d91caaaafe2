"""The heading where no yaw is commanded: ArduCopter's AutoYaw by WP_YAW_BEHAVIOR.

GUIDED targets without yaw or yaw rate (a ground station's "go here", a velocity stream with
both ignored), AUTO's legs and, with WP_YAW_BEHAVIOR 1 or 3, RTL's return turn the vehicle to
its direction of travel (AC_PosControl's calculate_yaw_and_rate_yaw: the reference's velocity,
above 5 % of the speed limit), at most at ATC_SLEW_YAW. ArduCopter 4.6.3 does so in the
conformance plan: its PVA line (yaw ignored) turned it to the line's 45°, the mask-3523 step
back to north, the AUTO mission's second leg to 90°.
"""

import itertools
import math

from sitl.autopilot import auto
from sitl.autopilot.control import euler_from_quat
from sitl.autopilot.core import RtlPhase
from sitl.autopilot.modes import Mode
from sitl.vehicle import Vehicle
from tests.sitl.test_autopilot import HOME_ALT_M, _item, airborne, send, vehicle

VEL_NO_YAW = 3527  # velocity only; yaw and yaw rate ignored
VEL_WITH_YAW = 3527 & ~0b0100_0000_0000  # the same with the yaw (0) given


def heading_deg(v: Vehicle) -> float:
    s = v.state
    return math.degrees(euler_from_quat((s.qw, s.qx, s.qy, s.qz))[2])


def fly_east(v: Vehicle, mask: int, speed_m_s: float, seconds: float) -> list[float]:
    """Stream an east velocity at 10 Hz for ``seconds``; the heading at every tick."""
    headings = []
    for k in range(v.clock.ticks(seconds)):
        if k % 40 == 0:
            send(v, mask, vel=(0.0, speed_m_s, 0.0))
        v.tick()
        headings.append(heading_deg(v))
    return headings


def test_a_target_without_yaw_turns_the_vehicle_to_its_travel_at_the_slew_rate() -> None:
    v = airborne(vehicle())
    assert abs(heading_deg(v)) < 1.0
    headings = fly_east(v, VEL_NO_YAW, 3.0, 6.0)
    assert abs(headings[-1] - 90.0) < 2.0
    # ATC_SLEW_YAW (60°/s): about 1.5 s for the quarter turn, not at once.
    rates = [(b - a) * 400.0 for a, b in itertools.pairwise(headings)]
    assert max(rates) < 60.0 * 1.1
    quarter = next(i for i, h in enumerate(headings) if h > 85.0) / 400.0
    assert 1.3 < quarter < 3.0
    # The turn does not throw the vehicle about.
    assert abs(v.state.pos_d_m + 10.0) < 0.2


def test_a_given_yaw_holds_and_behaviour_0_never_turns() -> None:
    given = airborne(vehicle())
    assert abs(fly_east(given, VEL_WITH_YAW, 3.0, 6.0)[-1]) < 1.0
    hold = airborne(vehicle(WP_YAW_BEHAVIOR=0))
    assert abs(fly_east(hold, VEL_NO_YAW, 3.0, 6.0)[-1]) < 1.0


def test_motion_slower_than_5_percent_of_the_speed_limit_keeps_the_heading() -> None:
    v = airborne(vehicle())  # WPNAV_SPEED 10 m/s: 0.5 m/s and under does not turn it
    assert abs(fly_east(v, VEL_NO_YAW, 0.4, 6.0)[-1]) < 1.0


def test_auto_faces_each_leg_and_rtl_keeps_its_heading_by_default() -> None:
    v = airborne(vehicle())
    ap = v.autopilot
    mission = [
        _item(0, auto.NAV_WAYPOINT, (0.0, 0.0), 0.0),
        _item(1, auto.NAV_WAYPOINT, (0.0, 30.0), 10.0, p1=1.0),  # east, a second's hold
        _item(2, auto.NAV_WAYPOINT, (-30.0, 30.0), 10.0, p1=1.0),  # then south
        _item(3, auto.NAV_RETURN_TO_LAUNCH),
    ]
    ap.set_mission(mission, HOME_ALT_M)
    assert ap.set_mode(Mode.AUTO, v.time_s).ok
    seen: dict[int, float] = {}
    rtl_headings = []
    for _ in range(v.clock.ticks(120.0)):
        v.tick()
        assert ap.auto is not None
        seen[ap.auto.current_seq] = heading_deg(v)  # the last heading of each item
        if ap.auto.current_seq == 3 and ap.rtl_phase in (RtlPhase.CLIMB, RtlPhase.RETURN):
            rtl_headings.append(heading_deg(v))
        if not ap.armed:
            break
    assert abs(seen[1] - 90.0) < 3.0
    assert abs(abs(seen[2]) - 180.0) < 3.0
    # WP_YAW_BEHAVIOR 2 (ArduCopter's default): RTL flies home north-west without turning
    # (its acceleration pushes the held heading by a few degrees; a turn would be 135°).
    assert rtl_headings and max(abs(abs(h) - 180.0) for h in rtl_headings) < 6.0
    assert not ap.armed


def test_look_ahead_faces_the_vehicles_velocity() -> None:
    v = airborne(vehicle(WP_YAW_BEHAVIOR=3))
    assert abs(fly_east(v, VEL_NO_YAW, 3.0, 6.0)[-1] - 90.0) < 3.0


def test_half_a_turn_commanded_while_flying_is_turned_to_not_jumped_to() -> None:
    # A heading jumped to while tilted turned the vehicle the shortest way to the new attitude,
    # through roll and pitch (34° at 6 m/s, beyond ANGLE_MAX); ArduCopter slews it.
    v = airborne(vehicle())
    fly_east(v, VEL_WITH_YAW, 6.0, 6.0)  # facing north, flying east: 13° to the east
    send(v, VEL_WITH_YAW, vel=(0.0, 6.0, 0.0))
    assert v.autopilot.condition_yaw(180.0, 0.0, 1.0, False).ok
    tilts, headings = [], []
    for _ in range(v.clock.ticks(2.8)):  # within GUID_TIMEOUT of that last setpoint
        v.tick()
        s = v.state
        roll, pitch, _ = euler_from_quat((s.qw, s.qx, s.qy, s.qz))
        tilts.append(max(abs(roll), abs(pitch)))
        headings.append(heading_deg(v))
    assert abs(headings[-1]) > 150.0  # most of the half turn, at ATC_SLEW_YAW
    assert abs(headings[400]) < 70.0  # a second in: about 60°, not there yet
    assert max(tilts) < math.radians(20.0)
    assert abs(v.state.pos_d_m + 10.0) < 0.3
