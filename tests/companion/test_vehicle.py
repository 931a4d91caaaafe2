"""The companion's MAVLink client over real UDP sockets, with a scripted vehicle on the far end.

Frames, attitude interpolation, ARVA readings turned into NED with the attitude of their own
instant, command retries, foreign systems, datagram batching and the flight log.
"""

import hashlib
import math
import pathlib
import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import signing
from companion import vehicle as vehicle_module
from companion.tlog import TlogWriter, read_tlog
from companion.vehicle import (
    ARVA_COMPID,
    COMMAND_ATTEMPTS,
    COMPANION_COMPID,
    DATAGRAM_BYTES,
    LinkError,
    Telemetry,
    VehicleLink,
    quat_from_euler,
    rotate,
)
from sitl.arva import ArvaReading as SitlReading
from sitl.peripheral import ArvaPeripheral
from tests.companion.scripted import GUIDED, ScriptedVehicle, rotation


def matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body → NED as the product of the three elementary rotations (yaw, pitch, roll)."""
    cz, sz = math.cos(yaw), math.sin(yaw)
    cy, sy = math.cos(pitch), math.sin(pitch)
    cx, sx = math.cos(roll), math.sin(roll)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return rz @ ry @ rx


def same_rotation(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    """Whether two quaternions turn every vector alike (q and −q are the same rotation)."""
    return all(
        np.allclose(rotate(a, v), rotate(b, v), atol=1e-9)  # type: ignore[arg-type]
        for v in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    )


# --- frames --------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_rotate_matches_the_rotation_matrix(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(50):
        roll, pitch = rng.uniform(-1.4, 1.4, 2)
        yaw = rng.uniform(-math.pi, math.pi)
        v = rng.standard_normal(3)
        q = quat_from_euler(roll, pitch, yaw)
        assert math.fsum(c * c for c in q) == pytest.approx(1.0)
        expected = matrix(roll, pitch, yaw) @ v
        np.testing.assert_allclose(rotate(q, tuple(v)), expected, atol=1e-12)
        np.testing.assert_allclose(rotation(roll, pitch, yaw), matrix(roll, pitch, yaw), atol=1e-12)


@pytest.mark.parametrize(
    ("euler_deg", "body", "ned"),
    [
        ((0, 0, 90), (1, 0, 0), (0, 1, 0)),  # nose east: forward is east
        ((0, 0, 180), (0, 1, 0), (0, -1, 0)),  # nose south: right is west
        ((0, 90, 0), (1, 0, 0), (0, 0, -1)),  # nose up: forward is up
        ((90, 0, 0), (0, 1, 0), (0, 0, 1)),  # rolled right: the right wing points down
    ],
)
def test_rotate_reads_the_body_axes_as_frd(
    euler_deg: tuple[float, float, float], body: tuple[float, ...], ned: tuple[float, ...]
) -> None:
    q = quat_from_euler(*(math.radians(a) for a in euler_deg))
    np.testing.assert_allclose(rotate(q, body), ned, atol=1e-12)  # type: ignore[arg-type]


# --- attitude interpolation ----------------------------------------------------------------


def yawed(deg: float) -> tuple[float, float, float, float]:
    return quat_from_euler(0.0, 0.0, math.radians(deg))


@pytest.mark.parametrize(
    ("yaw0", "yaw1", "f", "expected"),
    [(0, 90, 0.25, 22.5), (0, 90, 0.5, 45), (170, -170, 0.5, 180), (-10, 30, 0.75, 20)],
)
def test_attitude_at_slerps_between_samples(
    yaw0: float, yaw1: float, f: float, expected: float
) -> None:
    tm = Telemetry()
    tm.attitude_history.extend([(1.0, yawed(yaw0)), (1.1, yawed(yaw1)), (1.2, yawed(yaw1))])
    q = tm.attitude_at(1.0 + 0.1 * f)
    assert q is not None
    assert same_rotation(q, yawed(expected))  # through ±180° the short way


def test_attitude_at_is_none_until_a_later_sample_brackets_the_time() -> None:
    tm = Telemetry()
    assert tm.attitude_at(0.0) is None
    tm.attitude_history.append((1.0, yawed(10)))
    assert tm.attitude_at(1.01) is None
    assert tm.attitude_at(1.0) == yawed(10)
    tm.attitude_history.append((1.02, yawed(20)))
    q = tm.attitude_at(1.01)
    assert q is not None and same_rotation(q, yawed(15))


# --- readings through a real link ------------------------------------------------------------


def reading(t: float, flux_body: tuple[float, float, float], channel: int = 2) -> SitlReading:
    return SitlReading(t, 12.5, flux_body, 1, channel)


def send_pose(vehicle: ScriptedVehicle, t: float, yaw_deg: float, north_m: float) -> None:
    """Attitude and position at ``t``, flying north at 10 m/s."""
    vehicle.time_s = t
    vehicle.euler_rad = (0.0, 0.0, math.radians(yaw_deg))
    vehicle.pos_ned_m = (north_m, 5.0, -10.0)
    vehicle.vel_ned_m_s = (10.0, 0.0, 0.0)
    vehicle.attitude()
    vehicle.local_position()


def test_a_reading_waits_for_the_attitude_of_its_own_instant(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    vehicle.heartbeat()
    send_pose(vehicle, 0.96, 0.0, 10.0)
    vehicle.arva(reading(1.0, (1.0, 0.0, 0.0)))  # measured at 1.00 s, nose between N and E
    vehicle.deliver()
    assert not link.readings, "resolved before the attitude at its time was known"
    send_pose(vehicle, 1.04, 90.0, 10.8)
    vehicle.deliver()
    (r,) = link.readings
    assert r.time_s == pytest.approx(1.0)
    assert (r.distance_m, r.channel, r.n_in_range) == (12.5, 2, 1)
    assert r.flux_body == (1.0, 0.0, 0.0)
    # Half-way between yaw 0° and 90°: forward is north-east.
    h = math.sqrt(0.5)
    np.testing.assert_allclose(r.flux_ned, (h, h, 0.0), atol=1e-6)
    np.testing.assert_allclose(r.pos_ned_m, (10.4, 5.0, -10.0), atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_readings_turn_into_ned_with_the_interpolated_attitude(
    link: VehicleLink, vehicle: ScriptedVehicle, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    vehicle.heartbeat()
    euler = [rng.uniform(-0.3, 0.3, 3) * (1, 1, 10) for _ in range(2)]
    for t, (roll, pitch, yaw) in zip((2.0, 2.02), euler, strict=True):
        flux = rng.standard_normal(3)
        flux /= np.linalg.norm(flux)
        vehicle.time_s = t
        vehicle.euler_rad = (roll, pitch, yaw)
        vehicle.attitude()
        vehicle.local_position()
        vehicle.arva(reading(t, (float(flux[0]), float(flux[1]), float(flux[2]))))
        vehicle.deliver()
        (r,) = link.readings
        link.readings.clear()
        # The flux in NED is R·flux_body with the attitude the vehicle reported (as floats).
        m = matrix(*(float(np.float32(a)) for a in (roll, pitch, yaw)))
        np.testing.assert_allclose(r.flux_ned, m @ np.array(r.flux_body), atol=1e-6)
        np.testing.assert_allclose(r.flux_body, flux, atol=1e-6)


@pytest.mark.parametrize(
    ("component", "name"),
    [(mavlink.MAV_COMP_ID_AUTOPILOT1, b"ARVA"), (ARVA_COMPID, b"OTHER")],
    ids=["arva-name-from-the-autopilot", "other-array-from-the-arva"],
)
def test_only_the_arva_components_arva_array_is_a_reading(
    link: VehicleLink, vehicle: ScriptedVehicle, component: int, name: bytes
) -> None:
    vehicle.heartbeat()
    send_pose(vehicle, 1.0, 0.0, 0.0)
    data = [10.0, 1.0, 0.0, 0.0, 1.0, 3.0] + [0.0] * 52
    vehicle.send(mavlink.MAVLink_debug_float_array_message(1_000_000, name, 1, data), component)
    send_pose(vehicle, 1.02, 0.0, 0.0)
    vehicle.deliver()
    assert not link.readings


@pytest.mark.parametrize("bad", [0, 1, 3], ids=["distance", "flux-x", "flux-z"])
def test_a_corrupt_reading_is_dropped(
    link: VehicleLink, vehicle: ScriptedVehicle, bad: int
) -> None:
    vehicle.heartbeat()
    send_pose(vehicle, 1.0, 0.0, 0.0)
    data = [10.0, 1.0, 0.0, 0.0, 1.0, 3.0] + [0.0] * 52
    data[bad] = math.nan
    vehicle.send(
        mavlink.MAVLink_debug_float_array_message(1_000_000, b"ARVA", 1, data), ARVA_COMPID
    )
    vehicle.arva(reading(1.0, (0.0, 1.0, 0.0)))
    send_pose(vehicle, 1.02, 0.0, 0.0)
    vehicle.deliver()
    (r,) = link.readings
    assert r.flux_body == (0.0, 1.0, 0.0)


# --- telemetry ----------------------------------------------------------------------------


INF, NAN = math.inf, math.nan


@pytest.mark.parametrize(
    "bad",
    [
        mavlink.MAVLink_attitude_message(1100, 0.0, 0.0, INF, 0.0, 0.0, 0.0),
        mavlink.MAVLink_attitude_message(1100, NAN, 0.0, 0.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_local_position_ned_message(1100, NAN, 0.0, -10.0, 0.0, 0.0, 0.0),
        mavlink.MAVLink_local_position_ned_message(1100, 0.0, 0.0, -10.0, 0.0, -INF, 0.0),
    ],
    ids=["yaw-inf", "roll-nan", "north-nan", "vel-east-inf"],
)
def test_a_pose_that_is_not_finite_is_dropped(
    link: VehicleLink, vehicle: ScriptedVehicle, bad: mavlink.MAVLink_message
) -> None:
    """One corrupt or forged frame (an attitude of infinite yaw) had stopped the companion
    with an internal error in flight, the vehicle left flying; now it is counted and dropped."""
    vehicle.heartbeat()
    send_pose(vehicle, 1.0, 30.0, 4.0)
    vehicle.send(bad)
    vehicle.deliver()
    tm = link.telemetry
    assert tm.pos_ned_m == (4.0, 5.0, -10.0) and tm.vel_ned_m_s == (10.0, 0.0, 0.0)
    assert tm.attitude == pytest.approx(quat_from_euler(0.0, 0.0, math.radians(30.0)))
    assert link.bad == 1
    send_pose(vehicle, 1.2, 40.0, 6.0)  # and the next good one is taken
    vehicle.deliver()
    assert link.telemetry.pos_ned_m == (6.0, 5.0, -10.0)


def test_one_far_future_time_does_not_move_the_vehicles_clock(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """A LOCAL_POSITION_NED of time_boot_ms 2^32 - 1 (corrupt, or forged from the vehicle's
    address) had moved the clock 49 days on for good, and its position was taken."""
    vehicle.heartbeat()
    send_pose(vehicle, 1.0, 30.0, 4.0)
    forged = mavlink.MAVLink_local_position_ned_message(2**32 - 1, 900.0, 0, -1.0, 0, 0, 0)
    vehicle.send(forged)
    vehicle.send(forged)  # its copy (a link that repeats datagrams) does not confirm it
    send_pose(vehicle, 1.2, 40.0, 6.0)
    vehicle.deliver()
    tm = link.telemetry
    assert tm.time_s == pytest.approx(1.2) and tm.position_time_s == pytest.approx(1.2)
    assert tm.pos_ned_m == (6.0, 5.0, -10.0) and link.bad == 2


def test_a_clock_jump_that_the_next_message_confirms_is_taken(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """After 39 s with the link down, the first message is held back; the next agrees."""
    vehicle.heartbeat()
    send_pose(vehicle, 1.0, 30.0, 4.0)
    vehicle.deliver()
    send_pose(vehicle, 40.0, 40.0, 6.0)  # its attitude is held, its position confirms it
    vehicle.deliver()
    tm = link.telemetry
    assert tm.time_s == pytest.approx(40.0) and tm.pos_ned_m == (6.0, 5.0, -10.0)
    assert link.bad == 1
    send_pose(vehicle, 40.2, 40.0, 8.0)
    vehicle.deliver()
    assert tm.time_s == pytest.approx(40.2) and link.bad == 1


def test_a_pose_older_than_the_last_is_dropped(link: VehicleLink, vehicle: ScriptedVehicle) -> None:
    """A datagram overtaken on the way, or a stale frame: a LOCAL_POSITION_NED of time 0 had
    set the position and its time back (the flight then ended LINK_LOST, the vehicle heard
    all along), and an old ATTITUDE went into the history out of order."""
    vehicle.heartbeat()
    send_pose(vehicle, 2.0, 30.0, 4.0)
    vehicle.send(mavlink.MAVLink_local_position_ned_message(0, 900.0, 0, -1.0, 0, 0, 0))
    vehicle.send(mavlink.MAVLink_attitude_message(1500, 0.0, 0.0, 2.0, 0, 0, 0))
    vehicle.deliver()
    tm = link.telemetry
    assert tm.pos_ned_m == (4.0, 5.0, -10.0) and tm.position_time_s == pytest.approx(2.0)
    assert [t for t, _ in tm.attitude_history] == [pytest.approx(2.0)]
    assert link.bad == 2
    send_pose(vehicle, 2.0, 30.0, 4.0)  # the same instant again (a duplicate): as it was
    send_pose(vehicle, 2.2, 40.0, 6.0)
    vehicle.deliver()
    assert tm.pos_ned_m == (6.0, 5.0, -10.0) and link.bad == 2


def test_a_message_whose_handling_fails_is_counted_not_raised(
    link: VehicleLink, vehicle: ScriptedVehicle, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Whatever a message does to its handler, the flight goes on."""

    def broken(*args: object) -> None:
        raise ValueError("math domain error")

    monkeypatch.setitem(vehicle_module._HANDLERS, "EKF_STATUS_REPORT", broken)
    vehicle.heartbeat()
    vehicle.send(mavlink.MAVLink_ekf_status_report_message(0x3FF, 0.1, 0.1, 0.1, 0.1, 0.1))
    send_pose(vehicle, 1.0, 0.0, 2.0)
    vehicle.deliver()
    assert link.bad == 1 and link.telemetry.pos_ned_m == (2.0, 5.0, -10.0)


def test_messages_from_another_system_are_ignored(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for msg, component in (
        (mavlink.MAVLink_heartbeat_message(2, 3, armed, GUIDED, 4, 3), 1),
        (mavlink.MAVLink_local_position_ned_message(500, 1.0, 1.0, -1.0, 0, 0, 0), 1),
        (mavlink.MAVLink_attitude_message(500, 0.0, 0.0, 1.0, 0, 0, 0), 1),
        (ArvaPeripheral.message(reading(0.5, (1.0, 0.0, 0.0))), ARVA_COMPID),
    ):
        vehicle.send(msg, component, sysid=7)  # another vehicle on the same link
    vehicle.pos_ned_m = (3.0, 4.0, -5.0)
    vehicle.local_position()  # the vehicle's own message, after the others
    vehicle.deliver()
    tm = link.telemetry
    assert not tm.heartbeat_seen and not tm.armed
    assert tm.pos_ned_m == (3.0, 4.0, -5.0)
    assert not tm.attitude_history and not link.readings
    vehicle.mode, vehicle.armed = GUIDED, True
    vehicle.slow_telemetry()
    vehicle.deliver()
    assert tm.heartbeat_seen and tm.armed and tm.custom_mode == GUIDED
    assert tm.home is not None and tm.gps_fix == 3


def test_pose_and_clock_come_only_from_the_autopilot_readings_only_from_the_receiver(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """A gimbal (component 154) of the same system: neither its pose nor its clock count."""
    gimbal = mavlink.MAV_COMP_ID_GIMBAL
    vehicle.time_s = 1.0
    vehicle.pos_ned_m = (3.0, 4.0, -5.0)
    vehicle.local_position()
    vehicle.attitude()
    for msg in (
        mavlink.MAVLink_local_position_ned_message(900_000, 100.0, 100.0, -1.0, 0, 0, 0),
        mavlink.MAVLink_attitude_message(900_000, 0.5, 0.5, 1.0, 0, 0, 0),
        ArvaPeripheral.message(reading(1.0, (1.0, 0.0, 0.0))),
    ):
        vehicle.send(msg, gimbal)
    # The receiver's component sending a pose is not the autopilot either.
    vehicle.send(
        mavlink.MAVLink_local_position_ned_message(1500, 9.0, 9.0, -9.0, 0, 0, 0), ARVA_COMPID
    )
    vehicle.sent_count -= 4  # what the link is to ignore: not waited for
    vehicle.local_position()  # the autopilot again, after the others
    vehicle.deliver()
    tm = link.telemetry
    assert tm.pos_ned_m == (3.0, 4.0, -5.0)
    assert tm.time_s == pytest.approx(1.0)
    assert len(tm.attitude_history) == 1 and not link.readings


def test_in_udpin_the_companion_talks_only_to_where_the_vehicle_spoke_from(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    """Before the vehicle is heard nothing is sent; then only to its address. A HEARTBEAT
    saying RTL from another address is dropped unread and counted; so is a ground station's."""
    port = link.conn.port.getsockname()[1]
    gcs = mavlink.MAVLink(None, 255, 190)
    spoof = mavlink.MAVLink(None, 1, 1)  # the vehicle's ids, from another socket
    armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
        intruder.bind(("127.0.0.1", 0))
        intruder.setblocking(False)
        intruder.sendto(
            mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs), ("127.0.0.1", port)
        )
        link.poll(0.5)
        link.heartbeat()
        link.flush()  # no one heard from yet: not sent to the ground station's address
        vehicle.mode = GUIDED
        vehicle.heartbeat()
        vehicle.deliver()
        assert link.udp is not None and link.udp.peer is not None
        intruder.sendto(
            mavlink.MAVLink_heartbeat_message(2, 3, armed, 6, 4, 3).pack(spoof),
            ("127.0.0.1", port),
        )
        vehicle.local_position()
        vehicle.deliver()  # read after the intruder's datagram, which came first
        assert link.telemetry.custom_mode == GUIDED and not link.telemetry.armed
        assert link.udp.foreign == 1
        link.heartbeat()
        setpoints(link, 3)
        got = vehicle.receive(timeout_s=5.0)
        assert [r.msg.get_type() for r in got][:1] == ["HEARTBEAT"]
        with pytest.raises(BlockingIOError):  # sent at once with the vehicle's copy
            intruder.recvfrom(65535)


def test_statustexts_and_parameters_are_kept(link: VehicleLink, vehicle: ScriptedVehicle) -> None:
    vehicle.time_s = 4.0
    vehicle.attitude()
    vehicle.statustext("PreArm: Battery below minimum")
    vehicle.send(mavlink.MAVLink_param_value_message(b"FS_GCS_ENABLE", 1.0, 9, 300, 12))
    vehicle.deliver()
    assert link.telemetry.statustexts == [
        (4.0, mavlink.MAV_SEVERITY_CRITICAL, "PreArm: Battery below minimum")
    ]
    assert link.telemetry.params == {"FS_GCS_ENABLE": 1.0}


# --- commands -----------------------------------------------------------------------------


def advance(vehicle: ScriptedVehicle, t: float) -> None:
    vehicle.step(t)


def test_an_unanswered_command_is_resent_then_given_up(
    link: VehicleLink, vehicle: ScriptedVehicle
) -> None:
    vehicle.answers[mavlink.MAV_CMD_COMPONENT_ARM_DISARM] = lambda msg: None  # never answers
    advance(vehicle, 0.0)
    link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    vehicle.receive()
    t = 0.0
    while t < 10.0:
        t = round(t + 0.1, 3)
        advance(vehicle, t)
        link.retry_commands()
        vehicle.receive()
        result = link.command_result(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        if result is not None:
            break
    sent = vehicle.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert [r.msg.confirmation for r in sent] == list(range(COMMAND_ATTEMPTS))
    assert all(r.msg.param1 == 1 for r in sent)
    gaps = np.diff([r.t_s for r in sent])
    assert np.all(gaps > 1.0) and np.all(gaps < 1.3), gaps  # one try a second
    assert result == -1
    assert t == pytest.approx(sent[-1].t_s + 1.1, abs=0.05)


@pytest.mark.parametrize(
    ("result", "after_tries"),
    [(mavlink.MAV_RESULT_ACCEPTED, 1), (mavlink.MAV_RESULT_DENIED, 1), (0, 3)],
    ids=["accepted-at-once", "denied-at-once", "accepted-at-the-third-try"],
)
def test_an_answer_ends_the_retries(
    link: VehicleLink, vehicle: ScriptedVehicle, result: int, after_tries: int
) -> None:
    tries = []

    def answer(msg: mavlink.MAVLink_message) -> int | None:
        tries.append(msg.confirmation)
        return result if len(tries) >= after_tries else None

    vehicle.answers[mavlink.MAV_CMD_DO_SET_MODE] = answer
    advance(vehicle, 0.0)
    link.set_mode(GUIDED)
    for k in range(1, 100):
        advance(vehicle, k * 0.1)
        link.retry_commands()
        vehicle.receive()
    assert link.command_result(mavlink.MAV_CMD_DO_SET_MODE) == result
    assert tries == list(range(after_tries))
    assert len(vehicle.commands(mavlink.MAV_CMD_DO_SET_MODE)) == after_tries


@pytest.mark.parametrize(
    ("ack_from", "counts"),
    [(ARVA_COMPID, True), (mavlink.MAV_COMP_ID_AUTOPILOT1, False)],
    ids=["from-the-arva", "from-the-autopilot"],
)
def test_an_ack_counts_only_from_the_commanded_component(
    link: VehicleLink, vehicle: ScriptedVehicle, ack_from: int, counts: bool
) -> None:
    vehicle.answers[mavlink.MAV_CMD_USER_1] = lambda msg: None
    advance(vehicle, 0.0)
    link.command(mavlink.MAV_CMD_USER_1, 3, component=ARVA_COMPID)
    (cmd,) = vehicle.receive()
    assert (cmd.msg.target_system, cmd.msg.target_component) == (1, ARVA_COMPID)
    assert cmd.msg.param1 == 3
    vehicle.ack(mavlink.MAV_CMD_USER_1, mavlink.MAV_RESULT_ACCEPTED, component=ack_from)
    advance(vehicle, 0.1)
    expected = mavlink.MAV_RESULT_ACCEPTED if counts else None
    assert link.command_result(mavlink.MAV_CMD_USER_1) == expected


# --- batching ------------------------------------------------------------------------------


@pytest.fixture
def listener() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    yield sock
    sock.close()


def setpoints(link: VehicleLink, n: int) -> None:
    for i in range(n):
        link.setpoint((float(i), 0.0, -10.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.5)


@pytest.mark.parametrize("n", [1, 5, 60])
def test_queued_messages_leave_in_as_few_datagrams_as_fit(listener: socket.socket, n: int) -> None:
    link = VehicleLink(f"udpout:127.0.0.1:{listener.getsockname()[1]}")
    try:
        setpoints(link, n)
        link.flush()
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        got: list[mavlink.MAVLink_message] = []
        sizes = []
        while len(got) < n:
            data = listener.recv(65536)
            sizes.append(len(data))
            got += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
    finally:
        link.close()
    size = sum(sizes) // n
    assert len(sizes) == math.ceil(n / (DATAGRAM_BYTES // size))
    assert max(sizes) <= DATAGRAM_BYTES
    assert [m.x for m in got] == [float(i) for i in range(n)]
    seqs = [m.get_seq() for m in got]
    assert seqs == [(seqs[0] + i) % 256 for i in range(n)]


def test_a_pymavlink_peer_receives_every_message_of_a_batch() -> None:
    peer = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="ardupilotmega")
    link = VehicleLink(f"udpout:127.0.0.1:{peer.port.getsockname()[1]}")
    try:
        link.heartbeat()
        setpoints(link, 40)
        link.statustext("VICTIM 1 47.421000 10.985000 +-0.4m")
        link.flush()
        got: list[mavlink.MAVLink_message] = []
        while len(got) < 42:
            msg = peer.recv_match(blocking=True, timeout=5.0)
            assert msg is not None, f"only {len(got)} of 42 messages arrived"
            got.append(msg)
    finally:
        link.close()
        peer.close()
    assert [m.get_type() for m in got] == (
        ["HEARTBEAT"] + ["SET_POSITION_TARGET_LOCAL_NED"] * 40 + ["STATUSTEXT"]
    )
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, 191) for m in got)
    assert got[-1].text == "VICTIM 1 47.421000 10.985000 +-0.4m"


# --- the flight log ------------------------------------------------------------------------


def test_every_message_in_and_out_lands_in_the_tlog_on_the_vehicle_clock(
    tmp_path: pathlib.Path,
) -> None:
    start_us = 1_700_000_000_000_000
    path = tmp_path / "flight.tlog"
    tlog = TlogWriter(path, start_unix_us=start_us)
    link = VehicleLink("udpin:127.0.0.1:0", tlog=tlog)
    vehicle = ScriptedVehicle.on(link, mode=GUIDED)
    try:
        for t in (0.5, 1.25, 4.0):
            vehicle.step(t)
            link.heartbeat()
            link.setpoint((1.0, 2.0, -3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
            link.command(mavlink.MAV_CMD_USER_1, 1, component=ARVA_COMPID)
            vehicle.receive()
        vehicle.deliver()  # the last answers
    finally:
        link.close()
        vehicle.close()
        tlog.close()
    logged = list(read_tlog(path))
    outgoing = [m for m in logged if m.msg.get_srcComponent() == COMPANION_COMPID]
    incoming = [m for m in logged if m.msg.get_srcComponent() != COMPANION_COMPID]
    assert len(incoming) == vehicle.sent_count
    assert [m.msg.get_type() for m in outgoing] == [r.msg.get_type() for r in vehicle.received]
    # Stamps: the run's start plus the vehicle's time when the message went in or out.
    start_s = start_us / 1e6
    for m in incoming:
        tb = getattr(m.msg, "time_boot_ms", None)
        if tb is not None:
            assert m.timestamp_s - start_s == pytest.approx(tb / 1000.0, abs=1e-5)
    for m, r in zip(outgoing, vehicle.received, strict=True):
        assert m.timestamp_s - start_s == pytest.approx(r.t_s, abs=1e-5)
    assert {m.msg.get_type() for m in outgoing} >= {
        "HEARTBEAT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "COMMAND_LONG",
    }
    stamps = [m.timestamp_s for m in logged]
    assert stamps == sorted(stamps)
    assert stamps[-1] - start_s == pytest.approx(4.0, abs=1e-5)


# --- signing ---------------------------------------------------------------------------------


def _forged(frame: bytes, stamp: int = 2**48 - 10) -> bytes:
    """``frame`` (signed) with a far-future timestamp and a signature that is not the key's."""
    out = bytearray(frame)
    out[-12:-6] = stamp.to_bytes(6, "little")
    out[-6:] = bytes(6)
    return bytes(out)


def test_a_forged_far_future_frame_does_not_lock_the_vehicle_out() -> None:
    """pymavlink alone would record the forged timestamp before it checks the signature, and
    refuse every later frame of the vehicle as old (StreamGuard)."""
    key = hashlib.sha256(b"avalanche rescue 2026").digest()
    link = VehicleLink("udpin:127.0.0.1:0", signing_key=key)
    vehicle = mavlink.MAVLink(None, 1, mavlink.MAV_COMP_ID_AUTOPILOT1)
    vehicle.signing.secret_key, vehicle.signing.sign_outgoing = key, True
    vehicle.signing.timestamp = signing.initial_timestamp()
    heartbeat = mavlink.MAVLink_heartbeat_message(2, 3, 0, GUIDED, 3, 3)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            port = link.conn.port.getsockname()[1]
            sock.sendto(_forged(heartbeat.pack(vehicle)), ("127.0.0.1", port))
            sock.sendto(heartbeat.pack(vehicle), ("127.0.0.1", port))
            deadline = time.monotonic() + 10.0
            while link.received < 1 and time.monotonic() < deadline:
                link.poll(0.2)
        assert link.telemetry.heartbeat_seen and link.telemetry.custom_mode == GUIDED
        assert link.bad >= 1
    finally:
        link.close()


def _reuse_bind(port: int) -> OSError | None:
    """What binding a second SO_REUSEADDR socket (pymavlink's udpin, another companion) to
    ``port`` on loopback gives: None if it shares the port."""
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        other.bind(("127.0.0.1", port))
    except OSError as exc:
        return exc
    finally:
        other.close()
    return None


def test_the_companions_port_is_its_alone() -> None:
    """Linux shares a port between SO_REUSEADDR sockets (and hands one in use out again for
    port 0): two programs would split a vehicle's stream and one answer the other's vehicle.
    The companion's port is refused to anyone else, and a port in use is refused to it."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as plain:
        plain.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        plain.bind(("127.0.0.1", 0))
        assert _reuse_bind(plain.getsockname()[1]) is None  # what pymavlink's socket allows
    link = VehicleLink("udpin:127.0.0.1:0")
    try:
        port = int(link.conn.port.getsockname()[1])
        assert isinstance(_reuse_bind(port), OSError)
        with pytest.raises(LinkError, match=f"cannot open udpin:127.0.0.1:{port}: .*in use"):
            VehicleLink(f"udpin:127.0.0.1:{port}")
    finally:
        link.close()
