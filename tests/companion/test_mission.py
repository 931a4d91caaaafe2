"""The mission's state machine, driven tick by tick against a scripted vehicle over real UDP.

The vehicle (tests/companion/scripted.py) answers as ArduCopter would and sits where the last
setpoint put it; its ARVA readings are scripted, or taken from the simulator's receiver model
around buried transmitters. Each test asserts what a rescue team or a drone developer would
see: the phases, the commands and setpoints sent, where the victims are reported.
"""

import json
import math
import pathlib
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import SearchConfig, parse_search_config
from companion.mission import NEAR_FLOOR_M, Fault, Mission, Outcome, Phase
from companion.resume import MissionState
from companion.runner import build_report, finish, run_mission
from companion.supervise import Bounds, Supervisor
from companion.vehicle import ARVA_COMPID, VehicleLink
from tests.companion.scripted import (
    GUIDED,
    HOME,
    LAND,
    RTL,
    SMALL_AREA,
    WIDE_AREA,
    Flight,
    LockstepPeer,
    Pulses,
    Received,
    ScriptedVehicle,
    buried,
    fly,
    fly_over,
    in_phase,
    phases,
    search_config,
    transition,
)

LOITER, BRAKE = 5, 17
GUID_TIMEOUT_S = 3.0
"""ArduCopter's default: how long it flies on along the last setpoint when the stream stops."""
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
MARK = mavlink.MAV_CMD_USER_1


def after(items: list[Received], t_s: float) -> list[Received]:
    return [r for r in items if r.t_s >= t_s - 1e-9]


def intervals_hz(vehicle: ScriptedVehicle) -> dict[int, float]:
    return {
        int(r.msg.param1): 1e6 / r.msg.param2
        for r in vehicle.commands(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
    }


def assert_continuous(setpoints: list[Received], cfg: SearchConfig) -> None:
    """No jump: each setpoint within one period's motion of the last (position, velocity)."""
    lim, dt = cfg.limits, cfg.setpoint_period_s
    p = np.array([[r.msg.x, r.msg.y, r.msg.z] for r in setpoints])
    v = np.array([[r.msg.vx, r.msg.vy, r.msg.vz] for r in setpoints])
    slack = 1.0 + 1e-4
    assert np.all(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1) <= lim.speed_m_s * dt * slack)
    assert np.all(np.abs(np.diff(p[:, 2])) <= max(lim.climb_m_s, lim.descent_m_s) * dt * slack)
    assert np.all(np.linalg.norm(np.diff(v[:, :2], axis=0), axis=1) <= lim.accel_m_s2 * dt * slack)
    # Near the floor the downward feed-forward tapers to zero at the floor (a stalled stream
    # must not carry the vehicle into the snow): d(taper·vz)/dt adds at most vz²/band.
    taper_rate = lim.descent_m_s**2 / NEAR_FLOOR_M
    assert np.all(np.abs(np.diff(v[:, 2])) <= (lim.vertical_accel_m_s2 + taper_rate) * dt * slack)
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(v))


# --- start-up --------------------------------------------------------------------------------


def test_connect_waits_for_the_autopilot_then_asks_for_streams_and_parameters(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(), link)
    # The ARVA peripheral's heartbeat is not the vehicle's.
    vehicle.send(
        mavlink.MAVLink_heartbeat_message(0, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3),
        ARVA_COMPID,
    )
    vehicle.time_s = 0.02
    vehicle.attitude()
    vehicle.deliver()
    mission.tick(0.04)
    got = vehicle.receive()
    assert mission.phase is Phase.CONNECT
    assert [r.msg.get_type() for r in got] == ["HEARTBEAT"]  # our own, once a second
    assert got[0].msg.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    # An onboard computer of the vehicle's own system, not a ground station (255).
    assert got[0].msg.get_srcSystem() == 1
    assert got[0].msg.get_srcComponent() == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER

    vehicle.heartbeat()
    vehicle.step(0.06)
    mission.tick(0.08)
    vehicle.receive()
    assert mission.phase is Phase.WAIT_HEALTHY
    hz = intervals_hz(vehicle)
    assert hz[mavlink.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(50.0)
    assert hz[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(25.0)  # control rate
    assert {
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    } <= hz.keys()
    (home,) = vehicle.commands(mavlink.MAV_CMD_REQUEST_MESSAGE)
    assert home.msg.param1 == mavlink.MAVLINK_MSG_ID_HOME_POSITION
    (params,) = vehicle.of_type("PARAM_REQUEST_LIST")  # so that the tlog holds them
    assert (params.msg.target_system, params.msg.target_component) == (1, 1)
    assert all(r.msg.target_system == 1 for r in vehicle.commands())


def test_nothing_is_timed_before_the_vehicles_clock_is_known(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """As ArduCopter: heartbeats only (no time_boot_ms) until a stream is asked for, its
    clock already at 55 s. The mission asks for the streams (EKF_STATUS_REPORT among them:
    ArduCopter sends it only in a stream nobody turned on) and starts timing its phases only
    at the vehicle's first time, not at 0 s."""
    mission = Mission(search_config(), link)
    vehicle.heartbeat()
    vehicle.deliver()
    mission.tick(0.0)
    mission.tick(0.04)
    vehicle.receive()
    assert mission.phase is Phase.CONNECT
    hz = intervals_hz(vehicle)
    assert hz[mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT] == pytest.approx(1.0)
    assert hz[mavlink.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(50.0)
    assert vehicle.of_type("PARAM_REQUEST_LIST") == []
    vehicle.time_s = 55.0
    fly(mission, vehicle, in_phase(Phase.WAIT_HEALTHY), max_s=1.0)
    t, _, _, why = transition(mission, Phase.WAIT_HEALTHY)
    assert t > 55.0 and "clock" in why
    assert len(vehicle.of_type("PARAM_REQUEST_LIST")) == 1


def test_a_jump_of_the_vehicles_clock_asks_for_home_once(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """A vehicle without a home, silent for 55 s (an outage, or a clock first known late):
    HOME_POSITION is asked for again once, not once a tick until a count catches up."""
    vehicle.home = None
    mission = Mission(search_config(), link)
    fly(mission, vehicle, in_phase(Phase.WAIT_HEALTHY), max_s=1.0)
    vehicle.time_s = 55.0
    fly(mission, vehicle, None, max_s=0.7)
    asked = [r for r in vehicle.commands(mavlink.MAV_CMD_REQUEST_MESSAGE) if r.t_s >= 55.0]
    assert len(asked) == 1


def test_a_take_off_without_positions_ends_and_names_them(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """Armed and taking off, the vehicle stops sending LOCAL_POSITION_NED: the take-off
    times out with the reason, instead of waiting unwatched for ever."""
    mission = Mission(search_config(), link)
    fly(mission, vehicle, in_phase(Phase.TAKEOFF), max_s=10.0)
    vehicle.local_position = lambda: None  # type: ignore[method-assign]
    link.telemetry.pos_ned_m = None
    fly(mission, vehicle, lambda m: m.phase is not Phase.TAKEOFF, max_s=90.0)
    assert mission.outcome is Outcome.ERROR
    assert mission.error == "take-off not seen: no position (LOCAL_POSITION_NED)"


@pytest.mark.parametrize(
    ("gps_fix", "home", "healthy"),
    [(3, HOME, True), (2, HOME, False), (0, HOME, False), (3, None, False)],
    ids=["3d-fix-and-home", "2d-fix", "no-fix", "no-home"],
)
def test_guided_is_asked_for_only_with_a_3d_fix_and_a_home(
    link: VehicleLink, vehicle: ScriptedVehicle, gps_fix: int, home: Any, healthy: bool
) -> None:
    vehicle.gps_fix, vehicle.home = gps_fix, home
    mission = Mission(search_config(), link)
    fly(mission, vehicle, None, max_s=10.0)
    modes = [r.msg.param2 for r in vehicle.commands(SET_MODE)]
    if healthy:
        assert phases(mission)[:4] == ["connect", "wait-healthy", "set-guided", "arm"]
        assert modes[0] == GUIDED
        assert mission.site is not None and mission.site.origin == HOME
    else:
        assert mission.phase is Phase.WAIT_HEALTHY
        assert modes == [] and vehicle.commands(ARM) == []
        # It keeps asking for the home position meanwhile, every 2 s, while it has none.
        asked = [r.t_s for r in vehicle.commands(mavlink.MAV_CMD_REQUEST_MESSAGE)]
        if home is None:
            assert len(asked) == 5 and min(np.diff(asked)) >= 2.0 - 1e-6
        else:
            assert len(asked) == 1


def test_a_vehicle_that_never_gets_healthy_is_an_error_without_arming(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    vehicle.gps_fix = 1
    mission = Mission(search_config(), link)
    t = fly(mission, vehicle, lambda m: m.done, max_s=90.0)
    assert t == pytest.approx(60.0, abs=0.5)
    assert mission.outcome is Outcome.ERROR and mission.phase is Phase.DONE
    assert mission.error is not None and "no GPS fix" in mission.error
    assert vehicle.commands(ARM) == [] and vehicle.setpoints() == []


def test_take_off_waits_for_the_ekf_to_use_gps(link: VehicleLink, vehicle: ScriptedVehicle) -> None:
    """As ArduCopter before "EKF3 IMU0 is using GPS": a fix, but CONST_POS_MODE (167)."""
    vehicle.ekf_flags = 167
    mission = Mission(search_config(), link)
    fly(mission, vehicle, None, max_s=10.0)
    assert mission.phase is Phase.WAIT_HEALTHY and vehicle.commands(SET_MODE) == []
    vehicle.ekf_flags = 831
    fly(mission, vehicle, in_phase(Phase.SET_GUIDED), max_s=2.0)


def test_an_ekf_that_never_uses_gps_is_named(link: VehicleLink, vehicle: ScriptedVehicle) -> None:
    vehicle.ekf_flags = 167
    mission = Mission(search_config(), link)
    fly(mission, vehicle, lambda m: m.done, max_s=90.0)
    assert mission.outcome is Outcome.ERROR
    assert mission.error == "not taking off: no EKF position (EKF_STATUS_REPORT)"
    assert vehicle.commands(ARM) == []


def test_no_search_without_a_transceiver_on_board(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """Healthy vehicle, but no ARVA receiver on the network: it must not take off to search."""
    vehicle.receiver = False
    mission = Mission(search_config(), link)
    fly(mission, vehicle, lambda m: m.done, max_s=90.0)
    assert mission.outcome is Outcome.ERROR
    assert mission.error is not None and "ARVA receiver" in mission.error
    assert vehicle.commands(ARM) == [] and vehicle.setpoints() == []


REASON = "PreArm: Compass not calibrated"


@pytest.mark.parametrize("refusals", [0, 3, None], ids=["at-once", "third-time", "never"])
def test_a_refused_arming_is_retried_then_reported_with_the_vehicles_reason(
    link: VehicleLink, vehicle: ScriptedVehicle, refusals: int | None
) -> None:
    tries: list[float] = []

    def answer(msg: mavlink.MAVLink_message) -> int:
        tries.append(vehicle.time_s)
        if refusals is None or len(tries) <= refusals:
            vehicle.statustext(REASON)  # ArduCopter says why, then refuses
            return mavlink.MAV_RESULT_DENIED
        vehicle.armed = True
        return mavlink.MAV_RESULT_ACCEPTED

    vehicle.answers[ARM] = answer
    mission = Mission(search_config(), link)
    fly(mission, vehicle, in_phase(Phase.TAKEOFF, Phase.DONE), max_s=60.0)
    gaps = np.diff(tries)
    assert np.all(gaps >= 1.0) and np.all(gaps < 1.3), gaps  # once a second
    if refusals is None:
        assert mission.phase is Phase.DONE and mission.outcome is Outcome.ERROR
        assert mission.error == f"arming refused: {REASON}"
        assert 25 <= len(tries) <= 31  # for the 30 s the pre-arm checks may need to settle
        assert vehicle.commands(TAKEOFF) == []
    else:
        assert len(tries) == refusals + 1
        assert mission.phase is Phase.TAKEOFF
        (takeoff,) = vehicle.commands(TAKEOFF)
        assert takeoff.msg.param7 == 10.0  # takeoff.altitude_m


def test_takeoff_climbs_without_setpoints_then_plans_and_starts_where_the_vehicle_is(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    cfg = search_config()
    mission = Mission(cfg, link)
    t_takeoff = fly(mission, vehicle, in_phase(Phase.TAKEOFF))
    # Not yet at altitude, still climbing: no plan, no setpoint (it would cancel the climb).
    fly(mission, vehicle, lambda m: vehicle.pos_ned_m[2] < -9.7)
    assert mission.phase is Phase.TAKEOFF and mission.plan is None
    t_transit = fly(mission, vehicle, in_phase(Phase.TRANSIT))
    assert t_transit - t_takeoff == pytest.approx(10.0 / 2.0, abs=0.2)  # the climb at 2 m/s
    assert mission.plan is not None and mission.plan.pattern.n_lines >= 1
    at = vehicle.pos_ned_m
    assert at[2] == pytest.approx(-10.0)
    fly(mission, vehicle, None, max_s=2.0)
    sp = vehicle.setpoints()
    assert min(r.t_s for r in sp) >= t_transit - 1e-9
    first = sp[0].msg
    assert (
        math.dist((first.x, first.y, first.z), at) <= cfg.limits.speed_m_s * cfg.setpoint_period_s
    )
    assert first.type_mask == mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    assert first.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED


def test_a_refused_takeoff_lands_the_armed_vehicle_and_says_why(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    def refuse(msg: mavlink.MAVLink_message) -> int:
        vehicle.statustext("Takeoff: motors not spinning")
        return mavlink.MAV_RESULT_FAILED

    vehicle.answers[TAKEOFF] = refuse
    mission = Mission(search_config(), link)
    fly(mission, vehicle, lambda m: m.done, max_s=30.0)
    assert mission.outcome is Outcome.ERROR
    assert mission.error == "take-off refused: Takeoff: motors not spinning"
    assert phases(mission)[-3:] == ["takeoff", "land", "done"]
    assert vehicle.commands(SET_MODE)[-1].msg.param2 == LAND
    assert not vehicle.armed


def test_an_unanswered_takeoff_lands_the_armed_vehicle_and_says_it_was_not_answered(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    # Every NAV_TAKEOFF lost (a link delaying datagrams by seconds, or dropping 90 %): the
    # error must not borrow the vehicle's last unrelated words ("Arming motors") as a reason.
    vehicle.answers[TAKEOFF] = lambda msg: None
    vehicle.statustext("Arming motors")
    mission = Mission(search_config(), link)
    fly(mission, vehicle, lambda m: m.done, max_s=60.0)
    assert mission.outcome is Outcome.ERROR
    assert mission.error == "take-off not answered (5 attempts, no COMMAND_ACK)"
    assert len(vehicle.commands(TAKEOFF)) == 5
    assert vehicle.commands(SET_MODE)[-1].msg.param2 == LAND
    assert not vehicle.armed


# --- search and approach ---------------------------------------------------------------------


def searching(mission: Mission, vehicle: ScriptedVehicle) -> float:
    """Fly the start-up until the pattern is being searched; the time."""
    return fly(mission, vehicle, in_phase(Phase.SEARCH))


@pytest.mark.parametrize(
    ("distances", "why"),
    [
        ([40.0, 38.0, 36.0, 36.0, 35.5], None),
        ([40.0, 36.0, 34.9], "channel 1 at 34.9 m, in approach range"),
        ([20.0], "channel 1 at 20.0 m, in approach range"),
        ([48.0, 44.0, 41.0, 42.0, 43.5], "channel 1 at 43.5 m, passing by"),
        ([49.0, 50.0, 50.0], None),
    ],
    ids=["stays-beyond-35m", "at-35m", "close-at-once", "passed-by", "faint-and-steady"],
)
def test_search_turns_into_an_approach_at_35m_or_when_a_signal_fades_again(
    link: VehicleLink, vehicle: ScriptedVehicle, distances: list[float], why: str | None
) -> None:
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    pulses = Pulses.of(distances, t0 + 0.5)
    vehicle.readings = pulses
    duration = 0.5 + 0.9 * len(distances) + 0.2
    fly(mission, vehicle, None if why is None else in_phase(Phase.APPROACH), max_s=duration)
    if why is None:
        assert mission.phase is Phase.SEARCH
        return
    t, _, _, reason = transition(mission, Phase.APPROACH)
    assert reason == why
    assert t == pytest.approx(pulses.times[-1])  # at the reading that decided it
    assert mission.leave_tau_s > 0.0  # where to come back to


@pytest.mark.parametrize(
    ("distance_m", "speed_m_s"),
    [(2.0, 0.5), (3.0, 0.6), (6.0, 1.2), (8.5, 1.7), (30.0, 2.0)],
)
def test_the_approach_speed_is_a_fifth_of_the_distance_between_its_limits(
    link: VehicleLink, vehicle: ScriptedVehicle, distance_m: float, speed_m_s: float
) -> None:
    """Eq. (8): v = clamp(d / 5, 0.5, 2) m/s (found at 1 m here, to see the lower limit)."""
    cfg = search_config(sensor={"found_range_m": 1.0})
    mission = Mission(cfg, link)
    searching(mission, vehicle)
    # The vehicle hovers where it is (it does not follow): the reading stays the same. A
    # vehicle that does not follow its setpoints is a fault: not watched in this test.
    vehicle.follow_setpoints = False
    mission.supervisor = Supervisor(Bounds(pos_h_m=math.inf, pos_v_m=math.inf, vel_m_s=math.inf))
    vehicle.readings = Pulses(lambda t: distance_m, flux_body=(0.0, 1.0, 0.0))
    t0 = fly(mission, vehicle, in_phase(Phase.APPROACH), max_s=3.0)
    fly(mission, vehicle, None, max_s=10.0)
    assert mission.phase is Phase.APPROACH
    sp = after(vehicle.setpoints(), t0)
    speeds = np.array([math.hypot(r.msg.vx, r.msg.vy, r.msg.vz) for r in sp])
    # Hovering, the readings do not tell the two sides of the flux axis apart: where the
    # background fit puts the transmitter (and so whether the sign flips once, near 5 s) is
    # up to the fit's numerics. The speed is what is checked, once any flip is over.
    settled = speeds[np.array([r.t_s for r in sp]) >= t0 + 7.0]
    np.testing.assert_allclose(settled, speed_m_s, rtol=1e-3)
    # Along the flux axis (body y = east, the vehicle's nose north), level.
    last = sp[-1].msg
    assert abs(last.vx) < 1e-3 and abs(last.vz) < 1e-6
    assert_continuous(vehicle.setpoints(), cfg)


@pytest.mark.parametrize("hold_s", [4.0, 3.0])
def test_a_signal_lost_for_the_hold_time_ends_the_approach_and_the_pattern_resumes(
    link: VehicleLink, vehicle: ScriptedVehicle, hold_s: float
) -> None:
    cfg = search_config(approach={"signal_hold_s": hold_s})
    mission = Mission(cfg, link)
    t0 = searching(mission, vehicle)
    pulses = Pulses.of([30.0, 29.0, 28.0], t0 + 0.5)
    vehicle.readings = pulses
    fly(mission, vehicle, in_phase(Phase.REJOIN), max_s=10.0)
    t_rejoin, _, _, why = transition(mission, Phase.REJOIN)
    assert why == f"signal lost for {hold_s:g} s"
    assert hold_s - 1e-6 < t_rejoin - pulses.times[-1] <= hold_s + 2 * cfg.setpoint_period_s
    # Until then it kept flying on the last reliable reading.
    held = [r for r in vehicle.setpoints() if pulses.times[-1] < r.t_s < t_rejoin]
    assert min(math.hypot(r.msg.vx, r.msg.vy) for r in held) > 0.5
    fly(mission, vehicle, in_phase(Phase.SEARCH), max_s=60.0)
    assert phases(mission)[-4:] == ["search", "approach", "rejoin", "search"]
    assert_continuous(vehicle.setpoints(), cfg)


# --- whole flights over buried transmitters ---------------------------------------------------


@pytest.fixture(scope="module")
def search_flight() -> Flight:
    """Two victims expected, one buried shallow: found, marked, then the whole area searched."""
    cfg = search_config(WIDE_AREA, expected=2)
    return fly_over(cfg, [buried((60.0, 40.0), 0.5, (0.0, 0.0, 1.0))])


@pytest.fixture(scope="module")
def all_found_flight() -> Flight:
    cfg = search_config(WIDE_AREA, expected=1)
    return fly_over(cfg, [buried((60.0, 40.0), 0.5, (0.0, 0.0, 1.0))])


def test_a_victim_is_found_marked_announced_and_the_search_goes_on(search_flight: Flight) -> None:
    f = search_flight
    m = f.mission
    assert phases(m) == [
        "connect",
        "wait-healthy",
        "set-guided",
        "arm",
        "takeoff",
        "transit",
        "search",
        "approach",
        "fine-search",
        "mark",
        "rejoin",
        "search",
        "assess",
        "return",
        "land",
        "done",
    ]
    assert transition(m, Phase.FINE_SEARCH)[3] == "found range"  # ≤ 2.5 m
    assert m.outcome is Outcome.AREA_COVERED
    (victim,) = m.victims
    truth = f.transmitters[0]
    assert victim.channel == truth.channel
    assert math.dist(victim.estimate.pos_ned_m, truth.pos_ned_m) < 0.1
    # Marked on the receiver: MAV_CMD_USER_1 to the ARVA (component 158) with the channel, after
    # the one at take-off that unmarked all (param2 1) that an earlier search had marked.
    clear, mark = f.vehicle.commands(MARK)
    assert (clear.msg.param1, clear.msg.param2) == (0, 1)
    assert clear.t_s == pytest.approx(f.at(Phase.TAKEOFF))
    assert (mark.msg.target_system, mark.msg.target_component) == (1, ARVA_COMPID)
    assert mark.msg.param1 == truth.channel
    assert mark.t_s == pytest.approx(f.at(Phase.MARK))
    assert victim.marked and f.receiver.marked_channels == {truth.channel}
    # Announced to the ground station by STATUSTEXT, as an alert, with where to dig.
    texts = [r.msg for r in f.vehicle.of_type("STATUSTEXT")]
    (alert,) = [t for t in texts if t.text.startswith("VICTIM")]
    assert alert.severity == mavlink.MAV_SEVERITY_ALERT
    word, vid, lat, lon, pm = alert.text.split()
    assert (word, vid) == ("VICTIM", "1")
    assert float(lat) == pytest.approx(victim.geodetic.lat_deg, abs=1e-6)
    assert float(lon) == pytest.approx(victim.geodetic.lon_deg, abs=1e-6)
    assert pm == f"+-{victim.estimate.uncertainty_m:.1f}m"
    assert victim.time_found_s == pytest.approx(f.at(Phase.MARK))


def test_the_search_resumes_where_it_left_the_pattern(search_flight: Flight) -> None:
    f = search_flight
    sp = f.vehicle.setpoints()
    left = [r for r in sp if r.t_s < f.at(Phase.APPROACH)][-1].msg
    t_back = [t[0] for t in f.mission.record.transitions if t[2] == "search"][-1]
    back = next(r for r in sp if r.t_s >= t_back - 1e-9).msg
    assert math.dist((left.x, left.y, left.z), (back.x, back.y, back.z)) < 1.0
    assert_continuous(sp, f.config)


def test_all_expected_victims_found_returns_home_and_lands(all_found_flight: Flight) -> None:
    f = all_found_flight
    m = f.mission
    assert phases(m)[-4:] == ["mark", "return", "land", "done"]
    assert m.outcome is Outcome.ALL_FOUND and len(m.victims) == 1
    # Home at the pattern height, then ArduCopter's LAND does the rest.
    t_land = f.at(Phase.LAND)
    last = [r for r in f.vehicle.setpoints() if r.t_s <= t_land][-1].msg
    assert math.dist((last.x, last.y, last.z), (0.0, 0.0, -f.config.pattern.altitude_m)) < 0.05
    assert f.vehicle.commands(SET_MODE)[-1].msg.param2 == LAND
    assert not after(f.vehicle.setpoints(), t_land + 0.05)
    assert m.mission_end_s == pytest.approx(f.at(Phase.DONE))
    assert not f.vehicle.armed and m.done
    assert_continuous(f.vehicle.setpoints(), f.config)


def plane(grad_n: float, grad_e: float) -> Callable[[float, float], float]:
    """The terrain's down coordinate for a plane through home rising grad_n, grad_e (m/m)."""
    return lambda n, e: -(grad_n * n + grad_e * e)


@pytest.mark.parametrize(
    ("grad", "depth_m", "moment"),
    [
        ((0.0, 0.0), 2.0, (0.0, 0.0, 1.0)),
        ((0.2, 0.0), 2.0, (0.0, 0.0, 1.0)),
        ((0.0, 0.1), 0.5, (1.0, 0.0, 0.0)),
        ((-0.1, 0.08), 1.0, (0.0, 0.6, 0.8)),
    ],
    ids=["flat-deep", "rising-north-deep", "rising-east-flat-moment", "sloped-tilted"],
)
def test_the_approach_never_goes_below_the_terrain_offset(
    grad: tuple[float, float], depth_m: float, moment: tuple[float, float, float]
) -> None:
    """Eq. (9–10): never closer to the terrain plane than approach.offset_to_plane_m."""
    ground = plane(*grad)
    alts = [HOME.alt_m - ground(n, e) for n, e in SMALL_AREA]
    cfg = parse_search_config(
        {"area": {"corners_ne_m": SMALL_AREA, "corner_alt_m": alts}, "victims": {"expected": 1}}
    )
    f = fly_over(cfg, [buried((35.0, 10.0), depth_m, moment, ground)])
    offset = cfg.approach.offset_to_plane_m
    clearance = np.array(
        [ground(r.msg.x, r.msg.y) - r.msg.z - offset for r in f.vehicle.setpoints()]
    )
    assert clearance.min() > -0.02, clearance.min()
    assert clearance.min() < 0.2  # it did go down to the offset: the test means something
    # A stalled stream: ArduCopter flies on along the last target (its velocity and
    # acceleration) until GUID_TIMEOUT, 3 s, then brakes at half WPNAV_ACCEL_Z (1 m/s²) from
    # at most the descent limit (1.5 m/s). From no setpoint may that come closer to the snow
    # than the supervision's TOO_LOW bound (0.75 m), so that the flight can go on after it.
    stall = GUID_TIMEOUT_S

    def stops_at(r: Any) -> float:
        vz = max(r.msg.vz, 0.0)
        v = cfg.limits.descent_m_s  # braked from as fast as it may descend
        drift = vz * stall + 0.5 * max(r.msg.afz, 0.0) * stall**2
        below = ground(r.msg.x + r.msg.vx * stall, r.msg.y + r.msg.vy * stall)
        return r.msg.z + drift + v * v / cfg.limits.vertical_accel_m_s2 - below

    reach = np.array([stops_at(r) for r in f.vehicle.setpoints() if r.msg.vz > 0.0])
    assert reach.max() < -0.75, f"a stalled stream stops {-reach.max():.2f} m above the snow"
    assert f.mission.outcome is Outcome.ALL_FOUND
    (victim,) = f.mission.victims
    assert math.dist(victim.estimate.pos_ned_m, f.transmitters[0].pos_ned_m) < 0.3
    assert_continuous(f.vehicle.setpoints(), cfg)


# --- the vehicle takes over --------------------------------------------------------------


@pytest.mark.parametrize(
    ("phase", "mode"),
    [
        (Phase.TRANSIT, RTL),
        (Phase.SEARCH, RTL),
        (Phase.SEARCH, LAND),
        (Phase.SEARCH, LOITER),
        (Phase.APPROACH, BRAKE),
    ],
)
def test_the_vehicle_leaving_guided_aborts_the_mission(
    link: VehicleLink, vehicle: ScriptedVehicle, phase: Phase, mode: int
) -> None:
    cfg = search_config()
    mission = Mission(cfg, link)
    if phase is Phase.APPROACH:
        t0 = searching(mission, vehicle)
        vehicle.readings = Pulses.of([20.0] * 20, t0 + 0.5)
    fly(mission, vehicle, in_phase(phase))
    fly(mission, vehicle, None, max_s=1.0)
    vehicle.mode = mode  # a failsafe, or the pilot
    vehicle.heartbeat()
    t_abort = fly(mission, vehicle, in_phase(Phase.ABORTED), max_s=0.2)
    assert mission.outcome is Outcome.ABORTED_FAILSAFE
    assert mission.error == f"vehicle left GUIDED (mode {mode})"
    # Hands off: no more setpoints or mode changes while the vehicle flies its failsafe.
    fly(mission, vehicle, None, max_s=3.0)
    assert not after(vehicle.setpoints(), t_abort)
    assert not after(vehicle.commands(SET_MODE), t_abort)
    assert mission.phase is Phase.ABORTED and not mission.done
    vehicle.armed = False  # down and disarmed: the mission is over
    vehicle.heartbeat()
    fly(mission, vehicle, lambda m: m.done, max_s=0.2)
    assert mission.phase is Phase.DONE and mission.outcome is Outcome.ABORTED_FAILSAFE
    assert_continuous(vehicle.setpoints(), cfg)


@pytest.mark.parametrize("shown", [True, False], ids=["a-bar", "no-display"])
def test_the_coverage_so_far_is_measured_for_a_display_only(
    link: VehicleLink, vehicle: ScriptedVehicle, shown: bool
) -> None:
    """The progress bar's coverage is measured every 30 s of search in the background; with no
    display to show it (a log, a campaign, a benchmark) not at all: on the default avalanche
    those measurements cost as much as the mission's fits."""
    mission = Mission(search_config(WIDE_AREA), link)
    mission.measure_progress = shown
    fly(mission, vehicle, lambda m: m.phase is Phase.SEARCH, max_s=120.0)
    fly(mission, vehicle, None, max_s=45.0)
    assert mission.phase is Phase.SEARCH
    if shown:
        # The newest measurement: already shown, or still in the worker (waited for here;
        # one asked for meanwhile is run once that one is taken).
        fraction, work, now = mission.coverage_progress, mission.background, mission.now_s
        while work.busy("progress"):
            now += 3600.0
            fraction = work.take("progress", now)[1]
        assert 0.0 < fraction < 1.0
    else:
        assert mission.coverage_progress == 0.0 and not mission.background.busy("progress")


# --- the runner's safety net ---------------------------------------------------------------


def test_a_fault_inside_the_mission_never_escapes_the_runner(tmp_path: pathlib.Path) -> None:
    """A search file for another site (339 km away) raises inside the tick: the runner logs it,
    ends the mission (the vehicle, still on the ground, is left alone; an armed one would be
    sent home by RTL), and the report is still written."""
    cfg = parse_search_config(
        {
            "area": {
                "corners_latlon_deg": [[46.0, 7.0], [46.0, 7.002], [46.001, 7.002], [46.001, 7.0]]
            }
        }
    )
    link = VehicleLink("udpin:127.0.0.1:0")
    vehicle = ScriptedVehicle(int(link.conn.port.getsockname()[1]))
    try:
        with LockstepPeer(vehicle, cfg.setpoint_period_s):
            mission = run_mission(cfg, link, lockstep=True)
    finally:
        link.close()
        vehicle.close()
    assert mission.outcome is Outcome.ERROR and mission.done
    assert not mission.measure_progress  # no display asked for the coverage so far
    assert mission.error is not None and mission.error.startswith("mission fault:")
    assert "area.corners_latlon_deg[0]" in mission.error and "20 km" in mission.error
    assert vehicle.commands(SET_MODE) == [] and vehicle.commands(ARM) == []
    assert mission.fault is Fault.MISSION_FAULT
    result = finish(mission, tmp_path, seed=None, truth_path=None)
    assert result.exit_code == 1
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["outcome"] == "ERROR" and report["victims"] == []


def test_a_receiver_that_falls_silent_sends_the_vehicle_home(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """Mid-search the transceiver stops answering: searching deaf is no search."""
    mission = Mission(search_config(), link)
    fly(mission, vehicle, lambda m: m.phase is Phase.SEARCH, max_s=120.0)
    vehicle.receiver = False
    t_silent = vehicle.time_s
    fly(mission, vehicle, lambda m: m.done, max_s=300.0)
    assert phases(mission)[-3:] == ["search", "aborted", "done"]
    assert mission.outcome is Outcome.ABORTED_FAILSAFE and mission.fault is Fault.RECEIVER_SILENT
    assert mission.error is not None and "no ARVA reading for 10 s" in mission.error
    # Sent home by the autopilot's own RTL, about 10 s after the last reading.
    (rtl,) = [r for r in vehicle.commands(SET_MODE) if r.msg.param2 == RTL]
    assert 9.0 < rtl.t_s - t_silent < 11.5
    assert not vehicle.armed


def test_a_resume_on_a_vehicle_restarted_since_does_not_take_off(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """The saved search began at 300 s of its vehicle's clock; this vehicle booted 20 s ago (a
    battery swap restarts it): resumed, it took off and mixed the two clocks in one report."""
    state = MissionState("search", (0.0, 0.0), 12.0, False, 300.0)
    vehicle.time_s = 20.0
    mission = Mission(search_config(), link, resume=state)
    fly(mission, vehicle, lambda m: m.done, max_s=30.0)
    assert mission.outcome is Outcome.ERROR
    assert mission.error is not None
    assert mission.error.startswith("not resuming: the vehicle's clock (")
    assert mission.fault is Fault.WRONG_VEHICLE
    assert "is behind the saved search's (300 s): it has been restarted since" in mission.error
    assert vehicle.commands(TAKEOFF) == []
    assert not vehicle.armed


def test_a_mission_stopped_before_take_off_reports_the_whole_area_as_a_hole(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(), link)
    fly(mission, vehicle, in_phase(Phase.ARM))
    assert mission.site is not None and mission.record.track == []
    report, _ = build_report(mission, seed=None, truth_path=None)
    assert report.coverage_fraction == 0.0
    (hole,) = report.holes
    assert hole.area_m2 >= mission.site.area.area_m2  # grid cells on the boundary: a bit more


@pytest.mark.parametrize("booted_later_s", [0.0, 600.0])
def test_a_resume_tells_a_restarted_vehicle_by_its_boot_time(
    link: VehicleLink, vehicle: ScriptedVehicle, booted_later_s: float
) -> None:
    """Restarted long enough ago, a vehicle's clock has passed the saved search's: its boot
    time (SYSTEM_TIME) still tells it from the one the search flew, which it took off again."""
    saved_boot = 1_765_000_000.0
    state = MissionState("search", (0.0, 0.0), 12.0, False, 5.0, vehicle_boot_unix_s=saved_boot)
    vehicle.time_s = 100.0
    vehicle.boot_unix_s = saved_boot + booted_later_s
    mission = Mission(search_config(), link, resume=state)
    if booted_later_s:
        fly(mission, vehicle, lambda m: m.done, max_s=30.0)
        assert mission.outcome is Outcome.ERROR
        assert mission.error == (
            "not resuming: the vehicle booted 600 s after the one the saved search flew: it has "
            "been restarted since; a take-over continues one flight (start a new search with "
            "fly, without --resume)"
        )
        assert vehicle.commands(TAKEOFF) == [] and not vehicle.armed
    else:
        fly(mission, vehicle, in_phase(Phase.TAKEOFF), max_s=30.0)
        assert mission.error is None


def test_another_vehicle_in_the_air_is_brought_home_not_taken_over(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """Another run's folder resumed by mistake against a vehicle in the air: it flew that
    search's plan and claimed a victim of another world, exit 0. Now nothing of the saved
    search is taken over, and the vehicle, whose companion is gone, is sent home."""
    saved_boot = 1_765_000_000.0
    state = MissionState("search", (0.0, 0.0), 12.0, False, 5.0, vehicle_boot_unix_s=saved_boot)
    vehicle.time_s = 400.0
    vehicle.boot_unix_s = saved_boot - 600.0
    vehicle.armed, vehicle.mode = True, GUIDED
    vehicle.pos_ned_m = (30.0, 20.0, -10.0)
    vehicle.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
    mission = Mission(search_config(), link, resume=state)
    fly(mission, vehicle, in_phase(Phase.ABORTED), max_s=30.0)
    assert mission.fault is Fault.WRONG_VEHICLE and mission.outcome is Outcome.ERROR
    assert vehicle.commands(SET_MODE)[-1].msg.param2 == RTL
    assert vehicle.setpoints() == []


@pytest.mark.parametrize("faults", [1, 2], ids=["once", "twice-in-a-row"])
def test_a_fault_reading_the_vehicle_sends_it_home(
    link: VehicleLink, vehicle: ScriptedVehicle, monkeypatch: pytest.MonkeyPatch, faults: int
) -> None:
    """Reading the vehicle's messages fails in flight (a bug: the decoder itself drops what it
    cannot take). It had ended the companion with an internal error, the vehicle left flying
    in GUIDED: now the vehicle is sent home, the mission ends in ERROR, and once is watched home
    as any other fault is (twice in a row, the mission ends at once)."""
    cfg = search_config()
    real_poll = link._poll_udp
    left = [faults]

    def poll(timeout_s: float) -> int:
        pos = link.telemetry.pos_ned_m
        if left[0] and link.telemetry.armed and pos is not None and pos[2] < -5.0:
            left[0] -= 1
            raise ValueError("math domain error")
        return real_poll(timeout_s)

    monkeypatch.setattr(link, "_poll_udp", poll)
    with LockstepPeer(vehicle, cfg.setpoint_period_s):
        mission = run_mission(cfg, link, lockstep=True)
    assert left == [0]
    assert mission.done and mission.outcome is Outcome.ERROR
    assert mission.fault is Fault.MISSION_FAULT and "math domain error" in (mission.error or "")
    assert vehicle.commands(SET_MODE)[-1].msg.param2 == RTL
    if faults == 1:
        assert not vehicle.armed  # watched until it landed and disarmed
