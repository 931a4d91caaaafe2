"""The scripted commands, flown the same way on ArduCopter's SITL and on the bundled SITL.

Each script is a function of a :class:`~tests.conformance.client.Client` that sends its
commands, paced by the vehicle's clock, and marks in the log when it starts (``<name>.start``,
with what :mod:`tests.conformance.metrics` needs to know: the start state, the target), when
its command changes (``<name>.<event>``) and when it ends (``<name>.end``). A script begins
where the previous one left the vehicle (positions are relative to the start), so that a
plan is one flight or a few, as a companion would fly them. The windows are fixed in
simulated time, the same for both vehicles.

The plans (:data:`PLANS`) are sequences of script names; ``full`` flies every script,
``short`` only those cheap enough for ``make test``.
"""

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, geodetic_from_ned
from tests.conformance.client import Client, ScriptError

ALT_M = 10.0
GUIDED, AUTO, RTL, LAND, BRAKE = 4, 3, 6, 9, 17

MASK_POS = 3576
MASK_VEL = 3527
MASK_POS_VEL = 3520
MASK_POS_VEL_ACC = 3072
MASK_3523 = 3523
"""x and y ignored, z given, velocity given: ArduCopter flies it as velocity only."""

EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128

TAKEOFF_WINDOW_S = 20.0
STEP_N_M = 30.0
STEP_WINDOW_S = 20.0
VEL_STEP_M_S = 3.0
VEL_STEP_S = 8.0
VEL_STOP_S = 7.0
VEL_RATE_HZ = 10.0
LINE_SPEED_M_S = 5.0
LINE_RAMP_S = 4.0
LINE_CRUISE_S = 10.0
LINE_HOLD_S = 6.0
LINE_HEADING_DEG = 45.0
LINE_RATE_HZ = 25.0
FAR_N_M = 99_999.0
FAR_WINDOW_S = 25.0
BRAKE_WINDOW_S = 8.0
M3523_CLIMB_M = 20.0
M3523_SPEED_M_S = 2.0
M3523_S = 6.0
TIMEOUT_STREAM_S = 6.0
TIMEOUT_WATCH_S = 10.0
MISSION_ALT_M = 15.0
MISSION_WAYPOINTS_NE_M = ((40.0, 0.0), (40.0, 30.0))
LAND_SIM_S = 60.0
RTL_SIM_S = 200.0
MISSION_SIM_S = 240.0
RTL_START_N_M = 40.0


# --- before the first flight -------------------------------------------------------------


def prepare(c: Client) -> None:
    """Streams at the rates the metrics need, then wait for the EKF to use GPS."""
    c.first_heartbeat()
    for msg_id, hz in (
        (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50.0),
        (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0),
        (mavlink.MAVLINK_MSG_ID_ATTITUDE, 10.0),
        (mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10.0),
        (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10.0),
        (mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 2.0),
    ):
        c.set_interval(msg_id, hz)

    def ekf_on_gps() -> bool:
        ekf = c.latest.get("EKF_STATUS_REPORT")
        return (
            ekf is not None
            and bool(ekf.flags & EKF_POS_HORIZ_ABS)
            and not ekf.flags & EKF_CONST_POS_MODE
            and "LOCAL_POSITION_NED" in c.latest
            and "GLOBAL_POSITION_INT" in c.latest
        )

    c.wait(ekf_on_gps, 120.0, "EKF using GPS")
    c.mark("prepare.ekf_on_gps")
    c.run_for(2.0)


# --- helpers ---------------------------------------------------------------------------------


def _hover_state(c: Client) -> dict[str, float]:
    x, y, z = c.ned()
    return {"x0": x, "y0": y, "z0": z}


def _wait_disarmed(c: Client, sim_s: float, what: str) -> None:
    c.wait(lambda: not c.armed, sim_s, what)


def _send_until_echoed(c: Client, mask: int, pos: tuple[float, float, float]) -> None:
    """One position target, sent again (once a second) until POSITION_TARGET_LOCAL_NED shows
    it in use: a single datagram is all the script means to send.

    In use: a later POSITION_TARGET_LOCAL_NED shows the target itself (ArduCopter echoes the
    commanded position) or, failing that, the mask sent (the bundled SITL echoes its shaped
    reference, which only reaches the target at the end)."""
    for _ in range(3):
        sent_s = c.t
        c.send_target(mask, pos)

        def echoed(sent_s: float = sent_s) -> bool:
            pt = c.latest.get("POSITION_TARGET_LOCAL_NED")
            if pt is None or pt.time_boot_ms / 1000.0 <= sent_s:
                return False
            at_target = abs(pt.x - pos[0]) < 0.5 and abs(pt.y - pos[1]) < 0.5
            return at_target or int(pt.type_mask) == mask

        try:
            c.wait(echoed, 1.0, "the target echoed")
            return
        except ScriptError:
            continue
    raise ScriptError(f"target {pos} never echoed")


def _zero_velocity(c: Client) -> Callable[[float], None]:
    return lambda t: c.send_target(MASK_VEL)


# --- the scripts ---------------------------------------------------------------------------


def takeoff(c: Client) -> None:
    """GUIDED, arm, NAV_TAKEOFF to 10 m at once after the arm ACK; a 20 s window."""
    if c.armed:
        raise ScriptError("takeoff: already armed")
    c.set_mode(GUIDED, tries=20)
    for i in range(20):
        if c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED:
            break
        if i == 19:
            raise ScriptError(f"arming refused: {c.recent_texts()}")
        c.run_for(1.0)
    gpi = c.latest["GLOBAL_POSITION_INT"]
    state = _hover_state(c)
    c.state.update(
        ground_z=state["z0"],
        home_ne=(state["x0"], state["y0"]),
        home_geo=(gpi.lat * 1e-7, gpi.lon * 1e-7, gpi.alt * 1e-3),
    )
    c.mark("takeoff.start", alt=ALT_M, **state)
    result = c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT_M)
    if result != mavlink.MAV_RESULT_ACCEPTED:
        raise ScriptError(f"NAV_TAKEOFF refused ({result}): {c.recent_texts()}")
    c.run_for(TAKEOFF_WINDOW_S - 0.1)
    c.mark("takeoff.end")


def position_step(c: Client) -> None:
    """One position-only target (3576) 30 m north of the hover; a 20 s window."""
    s = _hover_state(c)
    target = (s["x0"] + STEP_N_M, s["y0"], s["z0"])
    c.mark("position_step.start", step=STEP_N_M, **s)
    _send_until_echoed(c, MASK_POS, target)
    c.run_for(STEP_WINDOW_S - 0.1)
    c.mark("position_step.end")


def velocity_step(c: Client) -> None:
    """3 m/s north (3527) resent at 10 Hz for 8 s, then 0 m/s at 10 Hz for 7 s."""
    s = _hover_state(c)
    c.mark("velocity_step.start", v=VEL_STEP_M_S, **s)
    c.start_stream(
        "velocity",
        lambda t: c.send_target(MASK_VEL, vel=(VEL_STEP_M_S, 0.0, 0.0)),
        VEL_RATE_HZ,
        VEL_STEP_S,
    )
    c.wait_stream()
    c.mark("velocity_step.stop", **_hover_state(c))
    c.start_stream("stop", _zero_velocity(c), VEL_RATE_HZ, VEL_STOP_S)
    c.wait_stream()
    c.mark("velocity_step.end")


def line_profile(tau: float) -> tuple[float, float, float]:
    """Distance, speed and acceleration along the PVA line ``tau`` s after its start: a
    raised-cosine speed ramp to 5 m/s in 4 s, 10 s at 5 m/s, the mirror ramp to rest."""
    v, ta, tc = LINE_SPEED_M_S, LINE_RAMP_S, LINE_CRUISE_S
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau < ta:
        w = math.pi / ta
        s = 0.5 * v * (tau - math.sin(w * tau) / w)
        return s, 0.5 * v * (1 - math.cos(w * tau)), 0.5 * v * w * math.sin(w * tau)
    s_ramp = 0.5 * v * ta
    if tau < ta + tc:
        return s_ramp + v * (tau - ta), v, 0.0
    s_cruise = s_ramp + v * tc
    u = tau - ta - tc
    if u < ta:
        w = math.pi / ta
        s = s_cruise + 0.5 * v * (u + math.sin(w * u) / w)
        return s, 0.5 * v * (1 + math.cos(w * u)), -0.5 * v * w * math.sin(w * u)
    return s_cruise + s_ramp, 0.0, 0.0


LINE_MOVE_S = 2 * LINE_RAMP_S + LINE_CRUISE_S


def pva_line(c: Client) -> None:
    """Position + velocity + acceleration (3072) along a straight line heading 45° at up to
    5 m/s, streamed at 25 Hz, then the end point held (still streamed) for 6 s."""
    s = _hover_state(c)
    t0 = c.t
    h = math.radians(LINE_HEADING_DEG)
    cn, ce = math.cos(h), math.sin(h)

    def send(t: float) -> None:
        d, v, a = line_profile(t - t0)
        c.send_target(
            MASK_POS_VEL_ACC,
            (s["x0"] + cn * d, s["y0"] + ce * d, s["z0"]),
            (cn * v, ce * v, 0.0),
            (cn * a, ce * a, 0.0),
        )

    c.mark("pva_line.start", t0=t0, heading_deg=LINE_HEADING_DEG, **s)
    c.start_stream("pva", send, LINE_RATE_HZ, LINE_MOVE_S + LINE_HOLD_S)
    c.wait_stream()
    c.mark("pva_line.end")


def mask_3523(c: Client) -> None:
    """Mask 3523 (x, y ignored; z 20 m higher and 2 m/s north given) at 10 Hz for 6 s, then
    0 m/s (3527) for 5 s: ArduCopter flies velocity only and keeps its height."""
    s = _hover_state(c)
    c.mark("mask_3523.start", v=M3523_SPEED_M_S, **s)
    c.start_stream(
        "3523",
        lambda t: c.send_target(
            MASK_3523, (0.0, 0.0, s["z0"] - M3523_CLIMB_M), (M3523_SPEED_M_S, 0.0, 0.0)
        ),
        VEL_RATE_HZ,
        M3523_S,
    )
    c.wait_stream()
    c.mark("mask_3523.stop")
    c.start_stream("stop", _zero_velocity(c), VEL_RATE_HZ, 5.0)
    c.wait_stream()
    c.mark("mask_3523.end")


def guided_timeout(c: Client) -> None:
    """3 m/s north at 10 Hz for 6 s, then nothing: GUID_TIMEOUT (3 s) brakes and holds."""
    s = _hover_state(c)
    c.mark("guided_timeout.start", v=VEL_STEP_M_S, **s)
    c.start_stream(
        "velocity",
        lambda t: c.send_target(MASK_VEL, vel=(VEL_STEP_M_S, 0.0, 0.0)),
        VEL_RATE_HZ,
        TIMEOUT_STREAM_S,
    )
    stream = c.stream
    c.wait_stream()
    assert stream is not None
    c.mark("guided_timeout.last_sent", last=stream.last_s)
    c.run_for(TIMEOUT_WATCH_S)
    c.mark("guided_timeout.end")


def far_setpoint(c: Client) -> None:
    """One position(+zero velocity) target (3520) 99,999 m north; 25 s, then BRAKE for 8 s
    and back to GUIDED (which holds there)."""
    s = _hover_state(c)
    c.mark("far_setpoint.start", **s)
    _send_until_echoed(c, MASK_POS_VEL, (FAR_N_M, s["y0"], s["z0"]))
    c.run_for(FAR_WINDOW_S - 0.1)
    c.mark("far_setpoint.brake")
    c.set_mode(BRAKE)
    c.run_for(BRAKE_WINDOW_S)
    c.set_mode(GUIDED)
    c.run_for(2.0)
    c.mark("far_setpoint.end")


def land(c: Client) -> None:
    """LAND from the hover; until disarmed, then 2 s."""
    s = _hover_state(c)
    c.mark("land.start", ground_z=c.state["ground_z"], **s)
    c.set_mode(LAND)
    _wait_disarmed(c, LAND_SIM_S, "LAND disarmed")
    c.mark("land.disarmed")
    c.run_for(2.0)
    c.mark("land.end")


def rtl(c: Client) -> None:
    """40 m north of home (a position target, 15 s), then RTL: climb to RTL_ALT (15 m),
    return, loiter 5 s, land; until disarmed, then 2 s."""
    home_n, home_e = c.state["home_ne"]
    s = _hover_state(c)
    _send_until_echoed(c, MASK_POS, (home_n + RTL_START_N_M, home_e, s["z0"]))
    c.run_for(15.0)
    s = _hover_state(c)
    c.mark("rtl.start", ground_z=c.state["ground_z"], home_n=home_n, home_e=home_e, **s)
    c.set_mode(RTL)
    _wait_disarmed(c, RTL_SIM_S, "RTL disarmed")
    c.mark("rtl.disarmed")
    c.run_for(2.0)
    c.mark("rtl.end")


def _mission_items(c: Client) -> list[tuple[int, int, float, float, float, float]]:
    """(command, frame, param1, lat, lon, alt) of: home, NAV_TAKEOFF 15 m, two waypoints, RTL."""
    lat, lon, alt = c.state["home_geo"]
    home = Geodetic(lat, lon, alt)
    items = [(mavlink.MAV_CMD_NAV_WAYPOINT, 0, 0.0, lat, lon, alt)]
    items.append((mavlink.MAV_CMD_NAV_TAKEOFF, 3, 0.0, 0.0, 0.0, MISSION_ALT_M))
    for n, e in MISSION_WAYPOINTS_NE_M:
        g = geodetic_from_ned(home, n, e, 0.0)
        items.append((mavlink.MAV_CMD_NAV_WAYPOINT, 3, 0.0, g.lat_deg, g.lon_deg, MISSION_ALT_M))
    items.append((mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 3, 0.0, 0.0, 0.0, 0.0))
    return items


def upload_mission(c: Client) -> None:
    """The MISSION protocol: MISSION_COUNT, each item as it is requested, MISSION_ACK."""
    items = _mission_items(c)
    acks: list[int] = []

    def answer(msg: object) -> None:
        mtype = msg.get_type()  # type: ignore[attr-defined]
        if mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)  # type: ignore[attr-defined]
            if 0 <= seq < len(items):
                cmd, frame, p1, lat, lon, alt = items[seq]
                c.conn.mav.mission_item_int_send(
                    1,
                    1,
                    seq,
                    frame,
                    cmd,
                    0,
                    1,
                    p1,
                    0,
                    0,
                    0,
                    round(lat * 1e7),
                    round(lon * 1e7),
                    alt,
                    0,
                )
        elif mtype == "MISSION_ACK":
            acks.append(int(msg.type))  # type: ignore[attr-defined]

    c.handlers.append(answer)
    try:
        for _ in range(3):
            c.conn.mav.mission_count_send(1, 1, len(items), 0)
            try:
                c.wait(lambda: bool(acks), 5.0, "MISSION_ACK")
                break
            except ScriptError:
                continue
    finally:
        c.handlers.remove(answer)
    if not acks or acks[-1] != mavlink.MAV_MISSION_ACCEPTED:
        raise ScriptError(f"mission upload: {acks or 'no MISSION_ACK'}")


def auto_mission(c: Client) -> None:
    """From the 10 m hover above home: upload (take-off to 15 m, two waypoints, RTL), AUTO;
    until disarmed, then 2 s. (Started in the air: in AUTO on the ground ArduCopter waits for
    the pilot's throttle before it takes off.)"""
    upload_mission(c)
    home_n, home_e = c.state["home_ne"]
    s = _hover_state(c)
    wps = [(home_n + n, home_e + e) for n, e in MISSION_WAYPOINTS_NE_M]
    c.mark(
        "auto_mission.start",
        ground_z=c.state["ground_z"],
        home_n=home_n,
        home_e=home_e,
        waypoints=wps,
        alt=MISSION_ALT_M,
        **s,
    )
    c.set_mode(AUTO)
    _wait_disarmed(c, MISSION_SIM_S, "AUTO mission disarmed")
    c.mark("auto_mission.disarmed")
    c.run_for(2.0)
    c.mark("auto_mission.end")


SCRIPTS: dict[str, Callable[[Client], None]] = {
    f.__name__: f
    for f in (
        takeoff,
        position_step,
        velocity_step,
        pva_line,
        mask_3523,
        guided_timeout,
        far_setpoint,
        land,
        rtl,
        auto_mission,
    )
}

PLANS: dict[str, tuple[str, ...]] = {
    "full": (
        "takeoff",
        "position_step",
        "velocity_step",
        "pva_line",
        "mask_3523",
        "guided_timeout",
        "far_setpoint",
        "land",
        "takeoff",
        "rtl",
        "takeoff",
        "auto_mission",
    ),
    "short": ("takeoff", "mask_3523", "guided_timeout", "far_setpoint", "land"),
}
"""Flights as sequences of scripts. A script flown twice is analysed the first time.

``short`` is what a user would notice first, and what ``make test`` checks on both vehicles:
a take-off, a mask ArduCopter reads differently from a naive one, a stream that stops, a
target 99,999 m away, and a landing (about 110 s of simulated time, 150 s on ArduCopter with
its wait for GPS)."""
