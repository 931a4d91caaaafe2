"""Believe the vehicle, not the plan: each fault of the vehicle or the receiver, named.

A scripted vehicle (real UDP MAVLink) does something else than it is told — disarms, lands,
drifts from its setpoints, sinks towards the snow, its receiver stamps readings on a clock of
its own — and the mission must name the fault, command the safe action and never report a
success. The end of the pattern is judged by the coverage of the reported track: holes are
flown while the battery allows, and what is left makes the outcome INCOMPLETE.
"""

import json
import math
import pathlib

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mission import Fault, Mission, Outcome, Phase
from companion.outcome import EXIT_CODES
from companion.runner import Lateness, finish
from companion.supervise import Departure, Supervisor
from companion.trajectory import State
from companion.vehicle import Telemetry, VehicleLink
from tests.companion.scripted import (
    GUIDED,
    LAND,
    RTL,
    SMALL_AREA,
    Pulses,
    ScriptedVehicle,
    fly,
    in_phase,
    phases,
    search_config,
    transition,
)

SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
LOITER = 5


def modes_sent(vehicle: ScriptedVehicle, since_s: float = 0.0) -> list[int]:
    return [int(r.msg.param2) for r in vehicle.commands(SET_MODE) if r.t_s >= since_s - 1e-9]


def searching(mission: Mission, vehicle: ScriptedVehicle, s: float = 3.0) -> float:
    """Fly until ``s`` seconds into the search pattern; the vehicle time then."""
    fly(mission, vehicle, in_phase(Phase.SEARCH), max_s=200.0)
    return fly(mission, vehicle, None, max_s=s)


def aborted(mission: Mission, vehicle: ScriptedVehicle, max_s: float = 10.0) -> float:
    return fly(mission, vehicle, in_phase(Phase.ABORTED, Phase.DONE), max_s=max_s)


def test_a_disarm_announced_before_its_heartbeat_is_named_disarmed_not_too_low(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    # ArduCopter says "Disarming motors" at once; HEARTBEAT comes at 1 Hz. A vehicle
    # disarmed low is on the snow before then: that is no TOO_LOW to answer with an RTL.
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    vehicle.follow_setpoints = False
    vehicle.armed = False
    vehicle.statustext("Disarming motors", mavlink.MAV_SEVERITY_INFO)
    n, e, _ = vehicle.pos_ned_m
    vehicle.pos_ned_m = (n, e, -0.3)
    t = aborted(mission, vehicle, max_s=0.3)
    assert t - t0 < 0.3
    assert mission.fault is Fault.VEHICLE_DISARMED
    assert RTL not in modes_sent(vehicle, since_s=t0)


def test_a_force_disarm_in_flight_is_named_and_nothing_more_is_commanded(
    link: VehicleLink, vehicle: ScriptedVehicle, tmp_path: pathlib.Path
) -> None:
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    vehicle.armed = False  # a third party's force-disarm: it falls
    vehicle.heartbeat()
    t = aborted(mission, vehicle, max_s=1.0)
    assert t - t0 < 0.2
    assert mission.outcome is Outcome.ABORTED_FAILSAFE
    assert mission.fault is Fault.VEHICLE_DISARMED
    fly(mission, vehicle, lambda m: m.done, max_s=1.0)
    assert not [r for r in vehicle.setpoints() if r.t_s > t + 1e-9]
    result = finish(mission, tmp_path, seed=None, truth_path=None)
    report = json.loads((tmp_path / "report.json").read_text())
    assert (report["outcome"], report["fault"]) == ("ABORTED_FAILSAFE", "VEHICLE_DISARMED")
    assert result.exit_code == EXIT_CODES[Outcome.ABORTED_FAILSAFE] != 0
    # Coverage counts only the few seconds flown, never the plan.
    assert 0.0 < report["coverage_fraction"] < 0.7 and report["holes"]


def test_a_crash_the_autopilot_detects_is_named_a_crash(
    link: VehicleLink, vehicle: ScriptedVehicle, tmp_path: pathlib.Path
) -> None:
    mission = Mission(search_config(), link)
    searching(mission, vehicle)
    # ArduCopter's crash check: its message, then the disarm.
    vehicle.statustext(
        "Crash: Disarming: AngErr=90>30, Accel=0.0<3.0", mavlink.MAV_SEVERITY_EMERGENCY
    )
    vehicle.armed = False
    vehicle.heartbeat()
    aborted(mission, vehicle, max_s=1.0)
    assert mission.fault is Fault.VEHICLE_CRASHED
    assert mission.error is not None and "AngErr=90>30" in mission.error
    fly(mission, vehicle, lambda m: m.done, max_s=1.0)
    finish(mission, tmp_path, seed=None, truth_path=None)
    report = json.loads((tmp_path / "report.json").read_text())
    assert (report["outcome"], report["fault"]) == ("ABORTED_FAILSAFE", "VEHICLE_CRASHED")


def test_a_crash_after_a_fault_is_told_in_the_report_too(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(), link)
    searching(mission, vehicle)
    vehicle.mode = LOITER  # a pilot takes it, then loses it
    vehicle.heartbeat()
    aborted(mission, vehicle, max_s=1.0)
    assert mission.fault is Fault.MODE_CHANGED
    vehicle.statustext("Crash: Disarming: AngErr=171>30, Accel=0.0<3.0")
    vehicle.armed = False
    vehicle.heartbeat()
    fly(mission, vehicle, lambda m: m.done, max_s=2.0)
    assert mission.fault is Fault.MODE_CHANGED
    assert mission.error is not None and mission.error.endswith(
        "; then the vehicle crashed (Crash: Disarming: AngErr=171>30, Accel=0.0<3.0)"
    )


def test_a_vehicle_that_lands_in_the_middle_of_the_search_is_told_to_land_and_disarm(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    vehicle.follow_setpoints = False
    vehicle.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
    vehicle.pos_ned_m = (*vehicle.pos_ned_m[:2], 0.0)
    vehicle.slow_telemetry()  # its land detector says so
    aborted(mission, vehicle)
    assert mission.fault is Fault.VEHICLE_LANDED
    assert modes_sent(vehicle, t0) == [LAND]
    fly(mission, vehicle, lambda m: m.done, max_s=20.0)
    assert mission.outcome is Outcome.ABORTED_FAILSAFE and not vehicle.armed


def test_a_vehicle_that_stops_following_its_setpoints_is_sent_home(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    vehicle.follow_setpoints = False  # it hovers (a stuck controller, a pilot's stick)
    t = aborted(mission, vehicle, max_s=10.0)
    assert mission.fault is Fault.TRACKING
    # Off by more than the bounds (6 m across or 3 m/s) for 2 s: at 5 m/s, within 4 s.
    assert 2.0 <= t - t0 <= 4.0
    assert modes_sent(vehicle, t0) == [RTL]
    fly(mission, vehicle, lambda m: m.done, max_s=120.0)
    assert not vehicle.armed and math.hypot(*vehicle.pos_ned_m[:2]) < 1.0


@pytest.mark.parametrize(
    ("lean_deg", "params", "says"),
    [
        (29.0, {"ANGLE_MAX": 3000.0}, "leaning 29° of the 30° it may (ANGLE_MAX)"),
        (29.0, {"ATC_ANGLE_MAX": 30.0}, "leaning 29° of the 30° it may (ATC_ANGLE_MAX)"),
        (15.0, {"ANGLE_MAX": 3000.0}, None),
        (29.0, {}, None),
    ],
)
def test_a_vehicle_left_behind_at_its_lean_limit_is_said_to_be_out_of_authority(
    lean_deg: float, params: dict[str, float], says: str | None
) -> None:
    # 10 m behind its setpoint in a storm: leaning 29° of ArduCopter's 30° (ANGLE_MAX 3000
    # cdeg in 4.6, ATC_ANGLE_MAX in degrees later) it cannot catch up, and the fault says so;
    # at 15°, or with the limit unknown, the fault says only what it measured.
    half = math.radians(lean_deg) / 2.0
    tm = Telemetry(
        armed=True,
        custom_mode=GUIDED,
        pos_ned_m=(0.0, 0.0, -10.0),
        position_time_s=0.0,
        attitude=(math.cos(half), 0.0, math.sin(half), 0.0),
        params=params,
    )
    supervisor = Supervisor()
    setpoint = State((10.0, 0.0, -10.0), (5.0, 0.0, 0.0))
    departures = []
    for k in range(31):
        tm.time_s = tm.position_time_s = 0.1 * k
        departures.append(supervisor.check(tm.time_s, tm, GUIDED, setpoint, None))
    d = departures[-1]
    assert d is not None and d.fault is Fault.TRACKING and d.action == RTL
    assert all(x is None for x in departures[:20])  # only after the 2 s it is given
    assert d.why.startswith("off the setpoint by 10.0 m across, 0.0 m up/down, 5.0 m/s"), d.why
    assert (says is not None and says in d.why) or (says is None and "leaning" not in d.why)


def test_a_vehicle_sinking_towards_the_snow_is_sent_home(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    vehicle.follow_setpoints = False
    n, e, _ = vehicle.pos_ned_m
    vehicle.pos_ned_m = (n, e, -0.5)  # 0.5 m above the snow (flat, at home's altitude)
    aborted(mission, vehicle, max_s=1.0)
    assert mission.fault is Fault.TOO_LOW
    assert modes_sent(vehicle, t0) == [RTL]


def test_a_rangefinder_that_sees_snow_the_plane_does_not_know_sends_it_home(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """10 m above the terrain plane, but the rangefinder reads 0.6 m: a block of debris the
    team's plane does not have. The rangefinder is believed."""
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    for _ in range(2):
        vehicle.send(
            mavlink.MAVLink_distance_sensor_message(
                vehicle.time_ms,
                20,
                4000,
                60,
                0,
                0,
                mavlink.MAV_SENSOR_ROTATION_PITCH_270,
                0,
                signal_quality=100,
            )
        )
        fly(mission, vehicle, None, max_s=0.1)
    assert mission.fault is Fault.TOO_LOW
    assert mission.error is not None and mission.error.startswith("0.60 m above the snow")
    assert modes_sent(vehicle, t0) == [RTL]


@pytest.mark.parametrize("offset_s", [-8.0, 100.0], ids=["stale", "ahead"])
def test_a_receiver_on_a_clock_of_its_own_is_a_receiver_fault(
    link: VehicleLink, vehicle: ScriptedVehicle, offset_s: float
) -> None:
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    vehicle.reading_clock_offset_s = offset_s
    t = aborted(mission, vehicle)
    assert mission.fault is Fault.RECEIVER_CLOCK
    # Three readings in a row (the "no signal" reading comes once a second).
    assert 2.0 <= t - t0 <= 4.5
    assert modes_sent(vehicle, t0) == [RTL]


def test_an_interrupted_search_returns_disarms_and_reports_what_was_found(
    link: VehicleLink, vehicle: ScriptedVehicle, tmp_path: pathlib.Path
) -> None:
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    mission.interrupt(t0)
    fly(mission, vehicle, lambda m: m.done, max_s=120.0)
    assert modes_sent(vehicle, t0) == [RTL]
    assert (mission.outcome, mission.fault) == (Outcome.INTERRUPTED, Fault.USER_STOP)
    assert not vehicle.armed and math.hypot(*vehicle.pos_ned_m[:2]) < 1.0
    result = finish(mission, tmp_path, seed=None, truth_path=None)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["outcome"] == "INTERRUPTED" and result.exit_code == 130


# --- the end of the pattern: coverage of the reported track ---------------------------------


def wide_spaced(**sections: dict[str, float]) -> dict[str, dict[str, float]]:
    """One line, 80 m wide strips, over a 50 m deep area: 25 m to both long edges."""
    return {"sensor": {"overlap_m": 20.0}, **sections}


def test_holes_the_pattern_left_are_flown_before_going_home(
    link: VehicleLink, vehicle: ScriptedVehicle, tmp_path: pathlib.Path
) -> None:
    cfg = search_config(SMALL_AREA, expected=0, **wide_spaced())
    mission = Mission(cfg, link)
    fly(mission, vehicle, lambda m: m.done, max_s=600.0)
    seen = phases(mission)
    assert "holes" in seen and seen[-3:] == ["return", "land", "done"]
    assert mission.outcome is Outcome.AREA_COVERED
    finish(mission, tmp_path, seed=None, truth_path=None)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["coverage_fraction"] == 1.0 and report["holes"] == []


def test_holes_left_for_want_of_battery_make_the_search_incomplete(
    link: VehicleLink, vehicle: ScriptedVehicle, tmp_path: pathlib.Path
) -> None:
    vehicle.battery_pct = 60
    cfg = search_config(SMALL_AREA, expected=0, **wide_spaced())
    mission = Mission(cfg, link)
    fly(mission, vehicle, in_phase(Phase.SEARCH), max_s=200.0)
    vehicle.battery_pct = 25  # above the reserve, below what the holes need
    fly(mission, vehicle, lambda m: m.done, max_s=600.0)
    assert "holes" not in phases(mission)
    assert mission.outcome is Outcome.INCOMPLETE
    result = finish(mission, tmp_path, seed=None, truth_path=None)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["outcome"] == "INCOMPLETE" and result.exit_code == 3
    assert report["coverage_fraction"] < 1.0
    # The hole lies along the north edge, 25 m from the only line (the legs from and to home
    # cover the south edge).
    (hole,) = report["holes"]
    assert hole["centre_ne_m"][0] > 50.0 and hole["area_m2"] > 100.0


def test_a_battery_at_its_reserve_ends_the_search_and_sends_the_vehicle_home(
    link: VehicleLink, vehicle: ScriptedVehicle, tmp_path: pathlib.Path
) -> None:
    """ArduCopter's battery failsafe only warns by default: the companion turns back."""
    vehicle.battery_pct = 80
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    vehicle.battery_pct = 19
    vehicle.slow_telemetry()
    aborted(mission, vehicle, max_s=1.0)
    assert mission.fault is Fault.BATTERY_LOW
    assert modes_sent(vehicle, t0) == [RTL]
    fly(mission, vehicle, lambda m: m.done, max_s=120.0)
    result = finish(mission, tmp_path, seed=None, truth_path=None)
    report = json.loads((tmp_path / "report.json").read_text())
    assert (report["outcome"], report["fault"]) == ("ABORTED_FAILSAFE", "BATTERY_LOW")
    assert result.exit_code != 0 and report["holes"]


def test_a_search_does_not_start_on_a_battery_too_low_for_it(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    vehicle.battery_pct = 35
    mission = Mission(search_config(), link)
    fly(mission, vehicle, lambda m: m.done, max_s=60.0)
    assert mission.outcome is Outcome.ERROR
    assert mission.error == "not taking off: battery at 35 % (at least 40 % to search)"
    assert not vehicle.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)


def test_the_default_spacing_covers_the_area_without_holes(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(SMALL_AREA, expected=0), link)
    fly(mission, vehicle, lambda m: m.done, max_s=600.0)
    assert "holes" not in phases(mission)
    assert mission.outcome is Outcome.AREA_COVERED
    assert mission.coverage is not None and mission.coverage.fraction == 1.0


def test_a_companion_that_cannot_keep_its_rate_says_so(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    vehicle.heartbeat()  # the companion's udpin learns where the vehicle is
    link.poll(1.0)
    period = 0.04
    lateness = Lateness(link, period)
    for k in range(300):  # 12 s of ticks, every tenth one run 0.2 s late
        t = k * period
        lateness.tick(t, t + (0.2 if k % 10 == 0 else 0.01))
    link.flush()
    vehicle.receive(timeout_s=1.0)
    texts = [r.msg.text for r in vehicle.of_type("STATUSTEXT")]
    assert texts == ["companion late: 26/251 ticks, worst 0.20 s"]
    assert lateness.total_late == 30


def test_a_companion_on_time_says_nothing(link: VehicleLink, vehicle: ScriptedVehicle) -> None:
    vehicle.heartbeat()
    link.poll(1.0)
    lateness = Lateness(link, 0.04)
    for k in range(600):
        lateness.tick(k * 0.04, k * 0.04 + 0.05)  # 1.25 periods behind: within the bound
    link.flush()
    assert not vehicle.receive(timeout_s=0.3)


# --- taking over a vehicle already in the air ------------------------------------------------


def airborne(vehicle: ScriptedVehicle, mode: int) -> None:
    vehicle.armed, vehicle.mode = True, mode
    vehicle.pos_ned_m = (2.0, 3.0, -10.0)
    vehicle.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR


@pytest.mark.parametrize("mode", [GUIDED, LOITER], ids=["GUIDED", "LOITER"])
def test_a_vehicle_already_flying_is_taken_over_without_a_second_take_off(
    link: VehicleLink, vehicle: ScriptedVehicle, mode: int
) -> None:
    airborne(vehicle, mode)
    mission = Mission(search_config(), link)
    fly(mission, vehicle, in_phase(Phase.TRANSIT), max_s=30.0)
    assert transition(mission, Phase.TRANSIT)[3] == "took over an airborne vehicle"
    assert vehicle.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM) == []
    assert vehicle.commands(mavlink.MAV_CMD_NAV_TAKEOFF) == []
    assert modes_sent(vehicle) == ([] if mode == GUIDED else [GUIDED])
    # A new search: whatever an earlier companion marked is unmarked, to be heard again.
    (unmark,) = vehicle.commands(mavlink.MAV_CMD_USER_1)
    assert unmark.msg.param2 == 1
    fly(mission, vehicle, in_phase(Phase.SEARCH), max_s=60.0)
    assert vehicle.armed


def test_a_vehicle_flying_its_own_rtl_is_left_to_it(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    airborne(vehicle, RTL)
    mission = Mission(search_config(), link)
    fly(mission, vehicle, in_phase(Phase.ABORTED, Phase.DONE), max_s=30.0)
    assert mission.outcome is Outcome.ERROR
    assert mission.error == "not taking over: the vehicle is flying its own RTL"
    assert modes_sent(vehicle) == [] and vehicle.setpoints() == []


def test_an_abandoned_approach_is_tried_again_before_going_home(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(SMALL_AREA, expected=1), link)
    t0 = searching(mission, vehicle, s=1.0)
    pulses = Pulses.of([30.0, 29.0, 28.0], t0 + 0.5)  # heard, then never again
    vehicle.readings = pulses
    fly(mission, vehicle, lambda m: m.done, max_s=600.0)
    seen = phases(mission)
    assert seen.count("approach") == 1 and "holes" in seen
    why = transition(mission, Phase.HOLES)[3]
    assert why.startswith("0 holes left, 1 transmitters to try again")
    # The pass goes through where it was last heard.
    (last,) = [r for r in mission.record.readings[1]][-1:]
    t_holes = transition(mission, Phase.HOLES)[0]
    track = [p for p in mission.record.track if p[0] >= t_holes]
    closest = min(math.dist(p[1:3], last.pos_ned_m[:2]) for p in track)
    assert closest < 1.0
    assert mission.outcome is Outcome.AREA_COVERED  # covered, though not everyone was found


def test_a_ten_second_link_outage_is_ridden_out_and_the_pattern_rejoined(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """The vehicle goes unheard for 10 s mid-search: no fault, the search goes on from where
    the vehicle was last heard, and the outage is on the mission's record."""
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle, s=10.0)
    assert mission.plan is not None
    tau0 = mission.plan.gen.path_time_s
    vehicle.mute = True
    fly(mission, vehicle, None, max_s=10.0)
    assert mission.phase is Phase.SEARCH and mission.link_out_since_s is not None
    held = [r.msg for r in vehicle.setpoints() if r.t_s > t0 + 4.0]
    assert held and math.hypot(held[-1].vx, held[-1].vy) < 0.05  # braked to a hover
    vehicle.mute = False
    t_back = fly(mission, vehicle, in_phase(Phase.REJOIN), max_s=1.0)
    ((start, end),) = mission.record.link_outages
    assert start == pytest.approx(t0, abs=0.3) and end == pytest.approx(t_back, abs=0.1)
    # Rejoined where the vehicle was last heard, not where the unheard setpoints had got to.
    assert mission.leave_tau_s == pytest.approx(tau0, abs=0.1)
    fly(mission, vehicle, in_phase(Phase.SEARCH), max_s=60.0)
    assert mission.fault is None and mission.outcome is None
    fly(mission, vehicle, None, max_s=20.0)
    assert mission.fault is None


def test_a_link_silent_for_thirty_seconds_is_lost_and_the_vehicle_sent_home(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    mission = Mission(search_config(), link)
    t0 = searching(mission, vehicle)
    vehicle.mute = True
    t = fly(mission, vehicle, lambda m: m.done, max_s=40.0)
    assert 29.5 <= t - t0 <= 31.0
    assert mission.outcome is Outcome.ABORTED_LINK and mission.fault is Fault.LINK_LOST
    assert EXIT_CODES[mission.outcome] != 0
    # The downlink is gone, but the uplink may not be: RTL is asked for all the same.
    assert modes_sent(vehicle, t0) == [RTL]


def test_far_from_home_the_battery_turns_the_vehicle_back_before_the_reserve() -> None:
    # 2 km out, using 0.05 % a second: the way home (400 s at 5 m/s, the descent, 30 s of
    # landing; 1.5 times over) costs about 33 %: the vehicle turns back at 53 %, not at the
    # fixed 20 % reserve, which from there would be crossed a kilometre short of home.
    tm = Telemetry(armed=True, custom_mode=GUIDED, home_ned_m=(0.0, 0.0, 0.0))
    supervisor = Supervisor()

    def at(t: float, pct: int, north_m: float) -> Departure | None:
        tm.time_s, tm.battery_remaining_pct, tm.pos_ned_m = t, pct, (north_m, 0.0, -10.0)
        return supervisor.check(t, tm, GUIDED, None, None)

    assert at(0.0, 90, 100.0) is None
    assert at(30.0, 88, 2000.0) is None  # the rate of use is not known yet: the reserve only
    assert at(700.0, 55, 2000.0) is None
    d = at(760.0, 52, 2000.0)
    assert d is not None and d.fault is Fault.BATTERY_LOW and d.action == RTL
    assert d.why == (
        "battery at 52 %: about 33 % to come home from 2000 m and the 20 % reserve: going home"
    )
    # Near home the same rate costs little: on to the reserve.
    assert at(1000.0, 40, 50.0) is None
    assert at(1300.0, 25, 50.0) is None
    assert at(1400.0, 19, 50.0) is not None


def test_a_vehicle_still_armed_when_the_companion_gives_up_waiting_is_said_to_be(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    # A pilot took it (LOITER) and keeps it in the air: the companion hands off, waits 600 s
    # for a disarm, then ends; the vehicle is still flying, and the last line must say so.
    mission = Mission(search_config(), link)
    searching(mission, vehicle)
    vehicle.mode = LOITER
    vehicle.follow_setpoints = False
    fly(mission, vehicle, lambda m: m.done, max_s=700.0)
    assert mission.fault is Fault.MODE_CHANGED
    assert mission.error is not None
    assert mission.error.endswith("; the vehicle is still armed after 600 s (mode 5)")
