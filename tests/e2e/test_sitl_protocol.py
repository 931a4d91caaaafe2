"""The SITL's MAVLink surface over real UDP, as ground stations and companions use it.

Parameters, missions and fences, requested messages and rates, time sync, command refusals,
MAVFTP, setpoint handling, garbage on the link; and the command line's error handling.
"""

import math
import re
import struct
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from sitl.autopilot.params import PARAMS
from tests.e2e.conftest import Connected, Launch
from tests.e2e.mavclient import REPO, GroundStation, mavlink

INT_TYPES = {
    mavlink.MAV_PARAM_TYPE_INT8,
    mavlink.MAV_PARAM_TYPE_INT16,
    mavlink.MAV_PARAM_TYPE_INT32,
}
HOME_LAT_E7, HOME_LON_E7, HOME_ALT_MM = 474210000, 109850000, 2600000
"""configs/world.yaml's home."""


@pytest.fixture
def vehicle(launch: Launch) -> Connected:
    """As conftest's, at ``--speedup 20``: nothing here depends on the pace."""
    return launch(speedup=20.0)


def collect(
    gs: GroundStation,
    mtype: str,
    done: Callable[[list[mavlink.MAVLink_message]], bool],
    timeout_s: float = 20.0,
    cond: Callable[[mavlink.MAVLink_message], bool] = lambda m: True,
) -> list[mavlink.MAVLink_message]:
    got: list[mavlink.MAVLink_message] = []

    def take(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        if m.get_type() == mtype and cond(m):
            got.append(m)

    gs.until(lambda g: done(got), 1e9, take, wall_timeout_s=timeout_s)
    return got


def count_in_sim_window(gs: GroundStation, mtype: str, seconds: float) -> int:
    """How many ``mtype`` messages carry a time_boot_ms within the next ``seconds`` sim s."""
    gs.sim_wait(0.5)  # let a new rate take effect
    start_ms = gs.time_boot_ms
    stamps: list[int] = []

    def take(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        if m.get_type() == mtype and m.get_srcComponent() == 1:
            stamps.append(m.time_boot_ms)

    gs.sim_wait(seconds + 0.5, take)
    return sum(start_ms < t <= start_ms + seconds * 1000 for t in stamps)


# --- parameters -------------------------------------------------------------------------------


def test_param_request_list_sends_every_parameter(vehicle: Connected) -> None:
    gs = vehicle.gs
    gs.conn.mav.param_request_list_send(1, 1)
    values = collect(
        gs, "PARAM_VALUE", lambda got: len({m.param_index for m in got}) >= len(PARAMS)
    )
    by_index = {m.param_index: m for m in values}
    n = len(PARAMS)
    assert sorted(by_index) == list(range(n))
    assert {m.param_count for m in values} == {n}
    assert [by_index[i].param_id for i in range(n)] == [s.name for s in PARAMS]
    for spec in PARAMS:
        m = by_index[[s.name for s in PARAMS].index(spec.name)]
        assert m.param_type == int(spec.ptype)
        assert m.param_value == pytest.approx(spec.default, rel=1e-6)
        if m.param_type in INT_TYPES:
            # ArduPilot's encoding: an integer's value sent as a float of integral value.
            assert m.param_value == int(m.param_value)
    assert by_index[0].param_id == "SYSID_THISMAV" and by_index[0].param_value == 1.0


@pytest.mark.parametrize(("name", "index"), [("SYSID_THISMAV", 0), ("WPNAV_SPEED", None)])
def test_param_request_read_by_name_and_by_index(
    vehicle: Connected, name: str, index: int | None
) -> None:
    gs = vehicle.gs
    names = [s.name for s in PARAMS]
    i = names.index(name) if index is None else index
    gs.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    by_name = gs.wait_type("PARAM_VALUE", lambda m: m.param_id == name)
    gs.conn.mav.param_request_read_send(1, 1, b"", i)
    by_index = gs.wait_type("PARAM_VALUE", lambda m: m.param_index == i)
    assert by_name.param_index == i and by_index.param_id == name
    assert by_name.param_value == by_index.param_value == PARAMS[i].default
    assert by_name.param_count == len(PARAMS)


def test_param_request_read_of_a_missing_parameter_says_so(vehicle: Connected) -> None:
    gs = vehicle.gs
    since = len(gs.statustexts)
    gs.conn.mav.param_request_read_send(1, 1, b"NO_SUCH", -1)
    assert gs.wait_statustext("Param NO_SUCH not found", since=since)
    gs.conn.mav.param_request_read_send(1, 1, b"", 9999)
    assert gs.wait_statustext("Param 9999 not found", since=since)


@pytest.mark.parametrize(
    ("name", "value", "answer", "ptype"),
    [
        ("WPNAV_SPEED", 500.0, 500.0, mavlink.MAV_PARAM_TYPE_REAL32),
        ("DISARM_DELAY", 4.4, 4.0, mavlink.MAV_PARAM_TYPE_INT8),
        ("RTL_ALT", 2500.0, 2500.0, mavlink.MAV_PARAM_TYPE_INT32),
    ],
)
def test_param_set_is_answered_with_the_new_value(
    vehicle: Connected, name: str, value: float, answer: float, ptype: int
) -> None:
    gs = vehicle.gs
    gs.conn.mav.param_set_send(1, 1, name.encode(), value, ptype)
    m = gs.wait_type("PARAM_VALUE", lambda m: m.param_id == name)
    assert (m.param_value, m.param_type) == (answer, ptype)
    gs.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
    assert gs.wait_type("PARAM_VALUE", lambda m: m.param_id == name).param_value == answer


@pytest.mark.parametrize(
    ("name", "value", "reason", "unchanged"),
    [
        ("NO_SUCH_PARAM", 1.0, "unknown parameter NO_SUCH_PARAM", None),
        ("ANGLE_MAX", 9000.0, "ANGLE_MAX: 9000 outside [1000, 8000]", 3000.0),
        ("FS_GCS_TIMEOUT", 0.5, "FS_GCS_TIMEOUT: 0.5 outside [2, 120]", 5.0),
        ("DISARM_DELAY", -3.0, "DISARM_DELAY: -3 outside [0, 127]", 10.0),
        ("GUID_TIMEOUT", math.nan, "GUID_TIMEOUT: nan is not a number", 3.0),
    ],
)
def test_param_set_refused_with_a_statustext(
    vehicle: Connected, name: str, value: float, reason: str, unchanged: float | None
) -> None:
    gs = vehicle.gs
    since = len(gs.statustexts)
    gs.conn.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
    text = gs.wait_statustext("Param set failed", since=since)
    # STATUSTEXT holds 50 characters: the reason may be cut short, never its start.
    assert text == f"Param set failed: {reason}"[:50]
    answer = gs.latest.get("PARAM_VALUE")  # sent in the same frame, just before
    if unchanged is not None:
        # As ArduPilot: the answer carries the value still in force.
        assert answer is not None and answer.param_id == name
        assert answer.param_value == unchanged
    else:
        assert answer is None


# --- missions and fences ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "mission_type",
    [
        mavlink.MAV_MISSION_TYPE_MISSION,
        mavlink.MAV_MISSION_TYPE_FENCE,
        mavlink.MAV_MISSION_TYPE_RALLY,
    ],
)
def test_mission_request_list_answered_with_a_count(vehicle: Connected, mission_type: int) -> None:
    gs = vehicle.gs
    gs.conn.mav.mission_request_list_send(1, 1, mission_type)
    m = gs.wait_type("MISSION_COUNT", lambda m: m.mission_type == mission_type)
    assert m.count == 0
    assert (m.target_system, m.target_component) == (255, 190)


def fence_square(half_deg: float, centre: tuple[int, int] = (HOME_LAT_E7, HOME_LON_E7)):
    lat, lon = centre
    d = round(half_deg * 1e7)
    return [(lat - d, lon - d), (lat - d, lon + d), (lat + d, lon + d), (lat + d, lon - d)]


def upload_fence(gs: GroundStation, vertices: list[tuple[int, int]]) -> int:
    """The mission protocol's upload of an inclusion polygon; returns the MISSION_ACK type."""
    fence = mavlink.MAV_MISSION_TYPE_FENCE
    gs.conn.mav.mission_count_send(1, 1, len(vertices), fence)
    for _ in vertices:
        req = gs.wait_type("MISSION_REQUEST_INT", lambda m: m.mission_type == fence, timeout_s=10.0)
        lat, lon = vertices[req.seq]
        gs.conn.mav.mission_item_int_send(
            1,
            1,
            req.seq,
            mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            0,
            1,
            len(vertices),
            0,
            0,
            0,
            lat,
            lon,
            0.0,
            fence,
        )
    ack = gs.wait_type("MISSION_ACK", lambda m: m.mission_type == fence, timeout_s=10.0)
    return int(ack.type)


def test_fence_upload_is_acknowledged_stored_and_enforced(vehicle: Connected) -> None:
    gs = vehicle.gs
    since = len(gs.statustexts)
    # A square 0.002° (about 220 m × 150 m) around... somewhere 1 km north of home.
    away = fence_square(0.001, (HOME_LAT_E7 + 90000, HOME_LON_E7))
    assert upload_fence(gs, away) == mavlink.MAV_MISSION_ACCEPTED
    assert gs.wait_statustext("Fence: polygon of 4 vertices", since=since)
    # Downloading gives it back.
    gs.conn.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_FENCE)
    assert gs.wait_type("MISSION_COUNT", lambda m: m.mission_type == 1).count == 4
    gs.conn.mav.mission_request_int_send(1, 1, 2, mavlink.MAV_MISSION_TYPE_FENCE)
    item = gs.wait_type("MISSION_ITEM_INT", lambda m: m.seq == 2)
    assert (item.x, item.y) == away[2]
    assert item.command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    # With the fence enabled, the vehicle (at home, outside it) refuses to arm, saying why.
    gs.conn.mav.param_set_send(1, 1, b"FENCE_ENABLE", 1, mavlink.MAV_PARAM_TYPE_INT8)
    gs.wait_type("PARAM_VALUE", lambda m: m.param_id == "FENCE_ENABLE")
    assert gs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_DENIED
    assert gs.wait_statustext("PreArm: Vehicle outside polygon fence", since=since)
    # A fence around home lets it arm.
    assert upload_fence(gs, fence_square(0.001)) == mavlink.MAV_MISSION_ACCEPTED
    assert gs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED


# --- requested messages, rates, time ----------------------------------------------------------


def test_autopilot_version_on_request_message(vehicle: Connected) -> None:
    gs = vehicle.gs
    result = gs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    v = gs.latest["AUTOPILOT_VERSION"]  # sent before the COMMAND_ACK
    assert v.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert v.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert v.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    assert v.flight_sw_version >> 24 == 4  # ArduCopter 4.x
    assert v.flight_sw_version & 0xFF == mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
    # The older request does the same.
    assert gs.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == 0


def test_ekf_status_reads_as_arducopters_once_gps_is_used(vehicle: Connected) -> None:
    """831 with a GPS fix, as ArduCopter 4.6.3 (docs/arducopter-4.6.3-probe.md): absolute
    horizontal position, and no CONST_POS_MODE (which a companion must read as not ready)."""
    gs = vehicle.gs
    assert gs.set_interval(mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 10) == 0
    flags = gs.wait_type("EKF_STATUS_REPORT").flags
    assert flags == 831
    assert flags & mavlink.EKF_POS_HORIZ_ABS and not flags & mavlink.EKF_CONST_POS_MODE


@pytest.mark.parametrize(
    "request_home",
    [
        (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION),
        (mavlink.MAV_CMD_GET_HOME_POSITION,),
    ],
)
def test_home_position(vehicle: Connected, request_home: tuple[int, ...]) -> None:
    gs = vehicle.gs
    gs.latest.pop("HOME_POSITION", None)
    assert gs.command(*request_home) == mavlink.MAV_RESULT_ACCEPTED
    home = gs.latest["HOME_POSITION"]  # sent before the COMMAND_ACK
    assert (home.latitude, home.longitude, home.altitude) == (
        HOME_LAT_E7,
        HOME_LON_E7,
        HOME_ALT_MM,
    )
    # Arming sets home where the vehicle stands (GPS error of a few decimetres) and sends it.
    gs.latest.pop("HOME_POSITION", None)
    assert gs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    home = gs.wait_type("HOME_POSITION", timeout_s=10.0)
    assert abs(home.latitude - HOME_LAT_E7) < 100  # 1e-7 degrees: 100 is about 1 m
    assert abs(home.longitude - HOME_LON_E7) < 150
    assert abs(home.altitude - HOME_ALT_MM) < 1000


@pytest.mark.parametrize("hz", [1.0, 4.0, 10.0, 20.0, 25.0, 50.0])
def test_set_message_interval_changes_the_rate(vehicle: Connected, hz: float) -> None:
    gs = vehicle.gs
    assert gs.set_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, hz) == mavlink.MAV_RESULT_ACCEPTED
    n = count_in_sim_window(gs, "ATTITUDE", 4.0)
    assert abs(n - 4.0 * hz) <= 1, f"{n} ATTITUDE in 4 sim s at {hz} Hz"


def test_set_message_interval_off_and_back_to_default(vehicle: Connected) -> None:
    gs = vehicle.gs
    attitude = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert gs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, -1) == 0
    assert count_in_sim_window(gs, "ATTITUDE", 3.0) == 0
    assert gs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, 0) == 0  # default: 4 Hz
    assert abs(count_in_sim_window(gs, "ATTITUDE", 3.0) - 12) <= 1
    # Messages that cannot be streamed, and absurd intervals, are refused.
    unknown = gs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 12345, 1e5)
    assert unknown == mavlink.MAV_RESULT_UNSUPPORTED
    assert gs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, attitude, -7) == 2


@pytest.mark.parametrize(("hz", "expected_hz"), [(10, 10.0), (25, 25.0)])
def test_request_data_stream_sets_a_group_rate(
    vehicle: Connected, hz: int, expected_hz: float
) -> None:
    gs = vehicle.gs
    gs.conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, hz, 1)
    assert abs(count_in_sim_window(gs, "ATTITUDE", 4.0) - 4 * expected_hz) <= 1
    gs.conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_POSITION, hz, 1)
    assert abs(count_in_sim_window(gs, "LOCAL_POSITION_NED", 4.0) - 4 * expected_hz) <= 1
    gs.conn.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 0, 0)
    assert count_in_sim_window(gs, "ATTITUDE", 2.0) == 0


def test_timesync_answered_with_the_sim_clock(vehicle: Connected) -> None:
    gs = vehicle.gs
    gs.sim_wait(1.0)
    ts1 = 123_456_789_012
    before_ms = gs.time_boot_ms
    gs.conn.mav.timesync_send(0, ts1)
    reply = gs.wait_type("TIMESYNC", lambda m: m.ts1 == ts1)
    gs.sim_wait(0.1)
    # tc1 is the vehicle's time in ns, its boot clock: no earlier than the messages sent before
    # the request (less one 20 ms frame) and no later than those sent after the reply. Bounded
    # by the vehicle's own messages, not by a tolerance that a loaded machine's wall clock
    # could exceed.
    assert before_ms - 20.0 <= reply.tc1 / 1e6 <= gs.time_boot_ms
    assert reply.tc1 > 0


def test_system_time_and_message_times_follow_the_sim_clock(vehicle: Connected) -> None:
    gs = vehicle.gs
    st = gs.wait_type("SYSTEM_TIME")
    t_boot = st.time_boot_ms
    gs.sim_wait(2.0)
    st2 = gs.wait_type("SYSTEM_TIME", lambda m: m.time_boot_ms > t_boot + 1500)
    dt_ms = st2.time_boot_ms - t_boot
    assert (st2.time_unix_usec - st.time_unix_usec) / 1000 == pytest.approx(dt_ms, abs=1)


# --- commands ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "command", [mavlink.MAV_CMD_DO_SET_SERVO, mavlink.MAV_CMD_DO_FLIGHTTERMINATION, 31999]
)
def test_unknown_command_refused_unsupported(vehicle: Connected, command: int) -> None:
    gs = vehicle.gs
    assert gs.command(command, 1, 2, 3) == mavlink.MAV_RESULT_UNSUPPORTED
    # COMMAND_INT too.
    gs.conn.mav.command_int_send(1, 1, 0, command, 0, 0, 1, 2, 3, 4, 0, 0, 0.0)
    ack = gs.wait_type("COMMAND_ACK", lambda m: m.command == command)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (255, 190)


@pytest.mark.parametrize(
    ("speedup", "mode", "reason"),
    [
        (1.0, None, "PreArm: GPS 1: Waiting for 3D fix"),  # right after boot
        (10.0, 9, "Arm: Mode not armable"),  # in LAND
        (10.0, 6, "Arm: Mode not armable"),  # in RTL
    ],
)
def test_refused_arm_is_denied_with_the_reason(
    launch: Launch, speedup: float, mode: int | None, reason: str
) -> None:
    c = launch(speedup=speedup, fix=mode is not None)
    gs = c.gs
    if mode is not None:
        assert gs.set_mode(mode) == mavlink.MAV_RESULT_ACCEPTED
    since = len(gs.statustexts)
    result = gs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert result == mavlink.MAV_RESULT_DENIED
    text = gs.wait_statustext(reason, since=since)
    assert text == reason
    assert gs.severities[gs.statustexts.index(text, since)] == mavlink.MAV_SEVERITY_CRITICAL
    hb = gs.vehicle_heartbeat()
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_takeoff_refused_when_not_armed(vehicle: Connected) -> None:
    gs = vehicle.gs
    assert gs.set_mode(4) == 0
    since = len(gs.statustexts)
    assert gs.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10) == 2
    assert gs.wait_statustext("Takeoff: vehicle not armed", since=since)
    assert gs.set_mode(99) == mavlink.MAV_RESULT_UNSUPPORTED
    assert gs.wait_statustext("Mode change failed: unknown mode 99", since=since)


def ftp_payload(seq: int, opcode: int, data: bytes = b"", session: int = 0) -> list[int]:
    header = struct.pack("<HBBBBBxI", seq, session, opcode, len(data), 0, 0, 0)
    return list((header + data).ljust(251, b"\0"))


@pytest.mark.parametrize(
    ("opcode", "data", "error"),
    [
        (4, b"@PARAM/param.pck?withdefaults=1", 10),  # OpenFileRO: FileNotFound
        (3, b"/", 7),  # ListDirectory: unknown command here
        (1, b"", 7),  # TerminateSession
    ],
)
def test_mavftp_is_answered_with_a_nak(
    vehicle: Connected, opcode: int, data: bytes, error: int
) -> None:
    gs = vehicle.gs
    gs.conn.mav.file_transfer_protocol_send(0, 1, 1, ftp_payload(41, opcode, data, session=3))
    reply = gs.wait_type("FILE_TRANSFER_PROTOCOL")
    p = bytes(reply.payload)
    seq, session, op, size, req_op = struct.unpack_from("<HBBBB", p)
    assert (seq, session, op, req_op) == (42, 3, 129, opcode)  # 129: NAK
    assert size >= 1 and p[12] == error
    assert (reply.target_system, reply.target_component) == (255, 190)


# --- setpoints --------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", [5, 17])  # LOITER, BRAKE
def test_setpoints_ignored_outside_guided(flying: Connected, mode: int) -> None:
    gs = flying.gs
    held = gs.local_ned()
    assert gs.set_mode(mode) == mavlink.MAV_RESULT_ACCEPTED

    def push(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        if m.get_type() == "LOCAL_POSITION_NED":
            g.position_target(3576, pos=(30.0, 30.0, -20.0))
            g.position_target(3527, vel=(0.0, 5.0, 0.0))

    gs.sim_wait(5.0, push)
    assert math.dist(gs.local_ned(), held) < 0.3
    assert gs.mode == mode


@pytest.mark.parametrize(
    ("mask", "frame", "pos", "vel", "yaw"),
    [
        (3576, mavlink.MAV_FRAME_LOCAL_NED, (12.0, -7.0, -14.0), None, None),
        (2552, mavlink.MAV_FRAME_LOCAL_NED, (5.0, 5.0, -10.0), None, 1.0),  # with yaw
        (3527, mavlink.MAV_FRAME_LOCAL_NED, None, (1.0, 2.0, 0.0), None),
        (3527 & ~0x800, mavlink.MAV_FRAME_LOCAL_NED, None, (0.0, 1.0, 0.0), None),  # yaw rate
        (3576, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, (4.0, -3.0, -2.0), None, None),
        (3576, mavlink.MAV_FRAME_BODY_OFFSET_NED, (6.0, 0.0, 1.0), None, None),
    ],
)
def test_position_target_echoes_the_target_in_use(
    flying: Connected,
    mask: int,
    frame: int,
    pos: tuple[float, float, float] | None,
    vel: tuple[float, float, float] | None,
    yaw: float | None,
) -> None:
    """The type mask, target and yaw the vehicle flies, in local NED (offset and body targets
    are reported where they are: the vehicle faces north, so body axes are NED ones)."""
    gs = flying.gs
    assert gs.set_interval(mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 10) == 0
    here = gs.local_ned()
    send: dict[str, Any] = {
        "pos": pos or (0.0, 0.0, 0.0),
        "vel": vel or (0.0, 0.0, 0.0),
        "yaw": yaw or 0.0,
        "yaw_rate": 0.3 if not mask & 0x800 else 0.0,
    }

    def stream(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        if m.get_type() == "LOCAL_POSITION_NED" and vel is not None:
            g.position_target(mask, frame=frame, **send)

    gs.position_target(mask, frame=frame, **send)
    gs.sim_wait(4.0, stream)
    t = gs.wait_type("POSITION_TARGET_LOCAL_NED", lambda m: m.time_boot_ms > gs.time_boot_ms - 150)
    assert t.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert t.type_mask & 0x3FF == mask & 0x3FF  # the triplets as sent
    if pos is not None:
        offset = frame != mavlink.MAV_FRAME_LOCAL_NED
        expected = tuple(h + p for h, p in zip(here, pos, strict=True)) if offset else pos
        assert (t.x, t.y, t.z) == pytest.approx(expected, abs=0.05)
    if vel is not None:
        assert (t.vx, t.vy, t.vz) == pytest.approx(vel, abs=0.05)
    if yaw is not None:
        # ArduCopter reports yaw as ignored and 0; here the heading flown to.
        assert not t.type_mask & 0x400
        assert t.yaw == pytest.approx(yaw, abs=1e-6)
    if send["yaw_rate"]:
        assert not t.type_mask & 0x800
        assert t.yaw_rate == pytest.approx(0.3)


# --- garbage on the link ----------------------------------------------------------------------


def packets(gs: GroundStation, rng: np.random.Generator) -> tuple[list[bytes], int]:
    """Seeded garbage: random bytes, truncated and corrupted packets, absurd setpoints.

    Returns the datagrams and how many of them are malformed beyond doubt (truncated, or
    corrupted in the payload or checksum: the CRC must catch every one).
    """
    mav = gs.conn.mav

    def packed(msg: mavlink.MAVLink_message) -> bytes:
        data = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(data)

    def valid() -> bytes:
        choice = int(rng.integers(3))
        if choice == 0:
            return packed(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        if choice == 1:
            return packed(mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1))
        return packed(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, 3576, *rng.uniform(-5, 5, 3), *([0.0] * 8)
            )
        )

    out: list[bytes] = []
    malformed = 0
    for _ in range(100):  # random bytes
        out.append(rng.bytes(int(rng.integers(1, 280))))
    for _ in range(100):  # truncated
        p = valid()
        out.append(p[: int(rng.integers(1, len(p)))])
        malformed += 1
    for _ in range(100):  # a byte of the payload or CRC flipped
        flipped = bytearray(valid())
        i = int(rng.integers(10, len(flipped)))  # past the 10-byte MAVLink 2 header
        flipped[i] ^= int(rng.integers(1, 256))
        out.append(bytes(flipped))
        malformed += 1
    absurd = [math.nan, math.inf, -math.inf, 1e9, -3e38, 1e30]
    for _ in range(100):  # well-formed setpoints the vehicle must refuse
        values = [float(rng.choice(absurd)) if rng.random() < 0.5 else 0.0 for _ in range(11)]
        values[int(rng.integers(0, 3))] = float(rng.choice(absurd))
        mask = int(rng.choice([3576, 3520, 3072, 2552]))
        frame = int(rng.choice([1, 7, 8, 9]))
        out.append(
            packed(
                mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *values)
            )
        )
    order = rng.permutation(len(out))
    return [out[i] for i in order], malformed


def test_a_stream_of_distinct_bad_setpoints_is_announced_once_a_second(flying: Connected) -> None:
    """Each rejection's text holds its value: 200 different bad values in about a second of
    simulated time must not become 200 STATUSTEXTs on the link."""
    gs = flying.gs
    since = len(gs.statustexts)
    t0 = gs.sim_s
    for k in range(200):
        gs.position_target(3527, vel=(500.0 + k, 0.0, 0.0))  # 500 m/s and up: each refused
    gs.sim_wait(1.0)
    rejected = [t for t in gs.statustexts[since:] if "rejected" in t]
    elapsed = gs.sim_s - t0
    assert 1 <= len(rejected) <= int(elapsed) + 1, (elapsed, rejected)


@pytest.mark.parametrize("seed", [1, 2])
def test_garbage_datagrams_are_survived_and_counted(flying: Connected, seed: int) -> None:
    gs = flying.gs
    held = gs.local_ned()
    datagrams, malformed = packets(gs, np.random.default_rng(seed))
    since = len(gs.statustexts)
    pending = list(datagrams)

    def spray(g: GroundStation, m: mavlink.MAVLink_message) -> None:
        # A few per message received: paced so that no socket buffer overflows.
        for _ in range(8):
            if pending:
                g.conn.write(pending.pop())

    gs.until(lambda g: not pending, 60.0, spray)
    gs.sim_wait(3.0)
    # Still flying where it was, still in GUIDED, still answering.
    assert math.dist(gs.local_ned(), held) < 0.5
    assert gs.mode == 4 and gs.armed
    assert any("rejected" in t for t in gs.statustexts[since:])
    gs.conn.mav.param_request_read_send(1, 1, b"SYSID_THISMAV", -1)
    assert gs.wait_type("PARAM_VALUE", lambda m: m.param_id == "SYSID_THISMAV").param_value == 1
    assert gs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION) == 0
    gs.position_target(3576, pos=(3.0, 0.0, -10.0))
    gs.until(lambda g: math.dist(g.local_ned(), (3.0, 0.0, -10.0)) < 0.3, 15.0)
    # Its exit line reports what it dropped.
    out = flying.stop()
    m = re.search(r"(\d+) bad datagrams dropped", out)
    assert m is not None, out
    assert int(m.group(1)) >= malformed
    assert "Traceback" not in out


# --- the command line -------------------------------------------------------------------------

WORLD = """\
home: {lat_deg: 47.4210, lon_deg: 10.9850, alt_m: 2600.0}
area: {corners_ne_m: [[20, -150], [20, 150], [170, 150], [170, -150]]}
transmitters: {count: 4, depth_m: [0.5, 2.0]}
"""


@pytest.mark.parametrize(
    ("args", "world", "field"),
    [
        (["--out", "bogus"], None, "--out"),
        (["--out", "udpout:127.0.0.1:99999"], None, "--out"),
        (["--out", "udpout:127.0.0.1:http"], None, "--out"),
        (["--speedup", "-1"], None, "--speedup"),
        (["--speedup", "0"], None, "--speedup"),
        (["--speedup", "nan"], None, "--speedup"),
        (["--speedup", "fast"], None, "--speedup"),
        (["--sysid", "0"], None, "--sysid"),
        ([], WORLD + "colour: red\n", "colour"),
        ([], WORLD.replace("count: 4", "count: 4, colour: red"), "transmitters.colour"),
        ([], WORLD.replace("lat_deg: 47.4210", "lat_deg: 147.0"), "home.lat_deg"),
        ([], "home: [1, 2\n", "world.yaml"),
    ],
)
def test_cli_errors_are_one_line_naming_the_field(
    tmp_path, args: list[str], world: str | None, field: str
) -> None:
    cmd = [sys.executable, "-m", "sitl", "--log-dir", str(tmp_path / "logs"), *args]
    if world is not None:
        path = tmp_path / "world.yaml"
        path.write_text(world)
        cmd += ["--world", str(path)]
    res = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert field in lines[0]
    assert lines[0].startswith("sitl: error:")
    assert "Traceback" not in res.stderr + res.stdout
    assert not (tmp_path / "logs").exists()  # nothing written


def test_cli_missing_world_file(tmp_path) -> None:
    missing = tmp_path / "nope.yaml"
    res = subprocess.run(
        [sys.executable, "-m", "sitl", "--world", str(missing)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 2
    assert res.stderr.strip() == f"sitl: error: {missing}: no such file"


def test_distance_sensor_only_with_a_rangefinder_fitted(vehicle: Connected) -> None:
    """As ArduCopter: no DISTANCE_SENSOR until RNGFND1_TYPE names one; then the downward
    reading in centimetres (orientation 25), one beyond the maximum when out of range."""
    gs = vehicle.gs
    seen: list[mavlink.MAVLink_message] = []
    gs.sim_wait(3.0, lambda g, m: seen.append(m) if m.get_type() == "DISTANCE_SENSOR" else None)
    assert seen == []
    gs.conn.mav.param_set_send(1, 1, b"RNGFND1_TYPE", 100, mavlink.MAV_PARAM_TYPE_INT8)
    gs.wait_type("PARAM_VALUE", lambda m: m.param_id == "RNGFND1_TYPE")
    on_ground = gs.wait_type("DISTANCE_SENSOR")
    assert (on_ground.orientation, on_ground.min_distance, on_ground.max_distance) == (25, 20, 700)
    assert on_ground.current_distance == 701 and on_ground.signal_quality == 1  # below 20 cm
    gs.take_off(5.0)
    gs.sim_wait(3.0)
    m = gs.wait_type("DISTANCE_SENSOR")
    assert m.current_distance == pytest.approx(500, abs=15) and m.signal_quality == 100
