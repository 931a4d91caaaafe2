"""The companion's MAVLink client: telemetry in, commands and setpoints out.

It speaks only standard MAVLink (common + ardupilotmega dialect) through pymavlink, so the same
code flies the bundled SITL or a real ArduCopter. Everything it learns is timed by the
vehicle's clock (``time_boot_ms`` / ``time_usec`` of the messages), never by the wall clock:
the mission runs at the vehicle's pace at any speed-up, and in lockstep it is deterministic.

Every message in either direction is written to the flight's tlog.
"""

import contextlib
import io
import logging
import math
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, geodetic_from_ned, signing
from avalanche.mavframes import encode_frame, parse_datagram
from companion.errors import CompanionError
from companion.peer import UdpPeer
from companion.tlog import TlogWriter

log = logging.getLogger(__name__)

COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
"""The companion is an onboard computer of the vehicle's own system (by default: its system id
is the target's). Not 255, a ground station's: a ground station on 255 would collide with it,
and MAVProxy (255 itself) would not show its STATUSTEXTs."""
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
ARVA_COMPID = mavlink.MAV_COMP_ID_PERIPHERAL
VEHICLE_COMPONENTS = (AUTOPILOT_COMPID, ARVA_COMPID)
"""Components of the target system the companion listens to; no other may take its ids."""
MAX_OTHER_SYSTEMS = 16
ARVA_MESSAGES = frozenset({"HEARTBEAT", "DEBUG_FLOAT_ARRAY", "COMMAND_ACK"})
"""What the receiver component may tell: its liveness, its readings, its answers."""
GUIDED = 4
EKF_NEEDED = mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ | mavlink.EKF_POS_HORIZ_ABS
"""EKF_STATUS_REPORT flags a search needs: attitude, horizontal velocity, absolute position."""
RTL = 6
LAND = 9

# pos + vel + acc + yaw (yaw rate ignored): the full state Ruckig produces.
SETPOINT_MASK = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
COMMAND_RETRY_S = 1.0
COMMAND_ATTEMPTS = 5
NOT_ANSWERED = -1
"""``command_result`` of a command none of whose attempts was answered (not a MAV_RESULT)."""
READING_WAIT_S = 0.2
"""How long a reading may wait for the attitude sample that brackets its time."""
READING_MAX_LEAD_S = 0.5
"""A reading stamped this far ahead of the vehicle's clock is on a clock of its own: passed on
at once (for the mission to refuse), never left to block the readings behind it."""
DATAGRAM_BYTES = 1400
UNTIMED_LOG_MAX = 20000
"""Messages held for the tlog until the vehicle's clock is known (a parameter download is about
1,400); beyond that they are written with the clock as it is."""


class LinkError(CompanionError):
    """The connection could not be opened or was lost."""


Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]
_S = TypeVar("_S")


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate a body-frame (FRD) vector into NED with the body→NED quaternion ``q``."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_vec × v;  v' = v + w t + q_vec × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def _slerp(a: Quat, b: Quat, f: float) -> Quat:
    dot = sum(p * q for p, q in zip(a, b, strict=True))
    if dot < 0.0:
        b = (-b[0], -b[1], -b[2], -b[3])
        dot = -dot
    if dot > 0.9995:
        out = tuple(p + f * (q - p) for p, q in zip(a, b, strict=True))
    else:
        th = math.acos(dot)
        s = math.sin(th)
        ka, kb = math.sin((1 - f) * th) / s, math.sin(f * th) / s
        out = tuple(ka * p + kb * q for p, q in zip(a, b, strict=True))
    n = math.sqrt(sum(c * c for c in out))
    return (out[0] / n, out[1] / n, out[2] / n, out[3] / n)


@dataclass(frozen=True)
class ArvaReading:
    """One ARVA reading with the pose it was taken at (companion's estimate)."""

    time_s: float
    distance_m: float
    """−1 when no transmitter is in range."""
    flux_body: Vec3
    flux_ned: Vec3
    """The flux axis turned into NED with the attitude at ``time_s`` (sign still arbitrary)."""
    n_in_range: int
    channel: int
    pos_ned_m: Vec3
    """The receiver's position at ``time_s``."""
    attitude: Quat

    @property
    def has_signal(self) -> bool:
        return self.channel >= 0 and self.distance_m >= 0.0


@dataclass
class Telemetry:
    """What the companion knows of the vehicle, from its messages."""

    time_s: float = 0.0
    """The vehicle's clock: latest time_boot_ms seen, seconds."""
    clock_known: bool = False
    """A message carrying the vehicle's clock has arrived (until then ``time_s`` is 0, not the
    vehicle's time). ArduCopter sends nothing with a time_boot_ms until it is asked for a
    stream: its heartbeats, acknowledgements and parameters carry no time."""
    heartbeat_seen: bool = False
    receiver_seen: bool = False
    """The ARVA receiver (component 158) has sent a heartbeat or a reading."""
    receiver_last_s: float = 0.0
    """When it was last heard from (vehicle time)."""
    custom_mode: int = -1
    armed: bool = False
    system_status: int = 0
    landed_state: int = 0
    gps_fix: int = 0
    gps_h_acc_m: float = 0.5
    """The GNSS's own 1-σ accuracy (GPS_RAW_INT h_acc), or a typical value until reported."""
    gps_v_acc_m: float = 0.8
    ekf_flags: int = 0
    pos_ned_m: Vec3 | None = None
    position_time_s: float = -math.inf
    """The vehicle's time of ``pos_ned_m`` (its LOCAL_POSITION_NED's time_boot_ms)."""
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    attitude: Quat = (1.0, 0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    home: Geodetic | None = None
    home_ned_m: Vec3 | None = None
    battery_remaining_pct: int = -1
    boot_unix_s: float | None = None
    """When the vehicle booted, Unix seconds (SYSTEM_TIME's time minus its boot time): one
    value a boot, so a restarted vehicle tells itself apart (None: not sent, or no GNSS time)."""
    rangefinder_m: float | None = None
    """The downward rangefinder's last valid reading (DISTANCE_SENSOR), along the body."""
    rangefinder_time_s: float = -math.inf
    statustexts: list[tuple[float, int, str]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    acks: dict[int, int] = field(default_factory=dict)
    attitude_history: deque[tuple[float, Quat]] = field(default_factory=lambda: deque(maxlen=512))
    position_history: deque[tuple[float, Vec3]] = field(default_factory=lambda: deque(maxlen=256))

    @property
    def origin(self) -> Geodetic | None:
        """The geodetic point of the local NED frame's origin (the EKF origin).

        LOCAL_POSITION_NED is relative to it; HOME_POSITION gives home both in lat/lon and in
        that local frame, so the origin is home moved back by its local offset (home moves when
        the vehicle arms; the origin does not).
        """
        if self.home is None or self.home_ned_m is None:
            return None
        n, e, d = self.home_ned_m
        return geodetic_from_ned(self.home, -n, -e, -d)

    @property
    def position_ok(self) -> bool:
        return self.gps_fix >= 3 and self.pos_ned_m is not None and self.home is not None

    @property
    def ekf_ok(self) -> bool:
        """The EKF estimates an absolute position (and is not holding a constant one).

        ArduCopter sends LOCAL_POSITION_NED only once its EKF uses GPS, about 40 s after boot
        on its own SITL; EKF_STATUS_REPORT says when (831 then; 167, CONST_POS_MODE, before).
        """
        flags = self.ekf_flags
        return flags & EKF_NEEDED == EKF_NEEDED and not flags & mavlink.EKF_CONST_POS_MODE

    def attitude_at(self, t: float) -> Quat | None:
        """The attitude at time ``t`` (slerp between samples); None if not bracketed yet."""
        h = self.attitude_history
        if not h or h[-1][0] < t:
            return None
        (t0, q0), (t1, q1) = _bracket(h, t)
        return q1 if t1 <= t0 else _slerp(q0, q1, (t - t0) / (t1 - t0))

    def position_at(self, t: float) -> Vec3 | None:
        """The position at time ``t``: interpolated, or a short extrapolation past the last."""
        h = self.position_history
        if not h:
            return None
        if h[-1][0] < t:
            # Slightly ahead of the last sample: extrapolate with the velocity.
            t1, p1 = h[-1]
            dt = min(t - t1, 0.2)
            v = self.vel_ned_m_s
            return (p1[0] + v[0] * dt, p1[1] + v[1] * dt, p1[2] + v[2] * dt)
        (t0, p0), (t1, p1) = _bracket(h, t)
        if t1 <= t0:
            return p1
        f = (t - t0) / (t1 - t0)
        return (
            p0[0] + f * (p1[0] - p0[0]),
            p0[1] + f * (p1[1] - p0[1]),
            p0[2] + f * (p1[2] - p0[2]),
        )


def _bracket(
    history: deque[tuple[float, _S]], t: float
) -> tuple[tuple[float, _S], tuple[float, _S]]:
    """The samples either side of ``t`` (both the first when ``t`` is before it).

    ``history`` is in time order and its last sample is not before ``t``.
    """
    prev = history[0]
    if t <= prev[0]:
        return prev, prev
    for sample in history:
        if sample[0] >= t:
            return prev, sample
        prev = sample
    return prev, prev


RECENT_READINGS = 32
"""How many readings back a repeat is recognised (a duplicate comes within a few)."""
CLOCK_JUMP_S = 5.0
"""A vehicle time this far ahead of its clock is taken only once a message of another type
confirms it (:meth:`TelemetryDecoder._take_time`). The autopilot streams several messages a
second, so a longer gap is a link that was down (the next message agrees) or one corrupt or
forged frame (a time_boot_ms of 2^32 - 1 had moved the clock forward for good: every wait and
timeout measured from it at once)."""


class TelemetryDecoder:
    """What the vehicle's messages say: its telemetry, and ARVA readings placed in NED.

    The live link and the offline rebuild of a report from a tlog both feed it the vehicle's
    messages in arrival order, so they agree to the bit on every reading.
    """

    def __init__(self, target_system: int = 1) -> None:
        self.target_system = target_system
        self.telemetry = Telemetry()
        self.readings: deque[ArvaReading] = deque()
        self._raw_readings: deque[tuple[float, mavlink.MAVLink_message]] = deque()
        self.received = 0
        self.bad = 0
        self.repeated = 0
        """Readings delivered twice (the same bytes), dropped."""
        self._recent_readings: deque[int] = deque(maxlen=RECENT_READINGS)
        self._refused: set[str] = set()
        self._clock_jump: tuple[float, str] | None = None
        """A time far ahead of the clock and its message's type, seen once, waiting for a
        message of another type to agree."""
        self.other_systems: set[int] = set()
        """Autopilots of other systems heard (ignored), for a clearer "no heartbeat"."""

    def feed(self, msg: mavlink.MAVLink_message) -> bool:
        """Take one message; False if it is not from the vehicle (and was ignored).

        The vehicle is its autopilot (pose, state, clock) and its receiver (heartbeat,
        readings, answers): another component of the same system, a camera or a gimbal,
        neither moves the pose nor sets the clock.
        """
        if msg.get_srcSystem() != self.target_system:
            if (
                msg.get_type() == "HEARTBEAT"
                and msg.get_srcComponent() == AUTOPILOT_COMPID
                and len(self.other_systems) < MAX_OTHER_SYSTEMS
            ):
                self.other_systems.add(msg.get_srcSystem())
            return False
        comp = msg.get_srcComponent()
        mtype = msg.get_type()
        if comp != AUTOPILOT_COMPID and not (comp == ARVA_COMPID and mtype in ARVA_MESSAGES):
            return False
        self.received += 1
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None and comp == AUTOPILOT_COMPID and not self._take_time(tb / 1000.0, mtype):
            self._refuse(mtype, "a time far ahead of the vehicle's clock, not yet confirmed")
            return True
        handler = _HANDLERS.get(mtype)
        if handler is None:
            return True
        finite = _FINITE.get(mtype)
        if finite is not None and not finite(msg):
            # An attitude of infinite yaw (a corrupt or forged frame) must not move the pose.
            self._refuse(mtype, "a value not finite")
            return True
        try:
            handler(self, msg, comp)
        except Exception as exc:  # a malformed message must never stop the flight
            self._refuse(mtype, repr(exc))
        return True

    def _take_time(self, t: float, mtype: str) -> bool:
        """Move the vehicle's clock to ``t`` (from a message of type ``mtype``); False for a
        jump that no message of another type has confirmed. Another type, as the autopilot's
        streams resuming give at once: a link that repeats a datagram (radios and the SITL's
        --link-duplicate do) would confirm a corrupt frame with its own copy. A forger on an
        unsigned link can still send two: signing (``--sign-key``) is what refuses those."""
        tm = self.telemetry
        if tm.clock_known and t > tm.time_s + CLOCK_JUMP_S:
            seen = self._clock_jump
            if seen is None or seen[1] == mtype or abs(t - seen[0]) > CLOCK_JUMP_S:
                self._clock_jump = (t, mtype)
                return False
        self._clock_jump = None
        tm.time_s = max(tm.time_s, t)
        tm.clock_known = True
        return True

    def _refuse(self, mtype: str, why: str) -> None:
        """A message from the vehicle that could not be taken: counted, said once a type."""
        self.bad += 1
        if mtype not in self._refused:
            self._refused.add(mtype)
            log.warning("%s from the vehicle dropped (%s); any more such are counted", mtype, why)

    # One handler per message type (:data:`_HANDLERS`); ``comp`` is the sender's component.

    def _on_heartbeat(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        tm = self.telemetry
        if comp == ARVA_COMPID:
            tm.receiver_seen = True
            tm.receiver_last_s = tm.time_s
        if comp == AUTOPILOT_COMPID:
            tm.heartbeat_seen = True
            tm.custom_mode = msg.custom_mode
            tm.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            tm.system_status = msg.system_status

    def _on_attitude(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        tm, t = self.telemetry, msg.time_boot_ms / 1000.0
        if tm.attitude_history and t < tm.attitude_history[-1][0]:
            self._refuse("ATTITUDE", "older than the last one (out of order, or stale)")
            return
        q = quat_from_euler(msg.roll, msg.pitch, msg.yaw)
        tm.attitude = q
        tm.yaw_rad = msg.yaw
        tm.attitude_history.append((t, q))
        self._resolve_readings()

    def _on_local_position(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        tm, t = self.telemetry, msg.time_boot_ms / 1000.0
        if t < tm.position_time_s:
            # A datagram overtaken on the way, or a stale frame (one of time 0 had set the
            # position back and, as the vehicle's last fix, ended the flight LINK_LOST).
            self._refuse("LOCAL_POSITION_NED", "older than the last one (out of order, or stale)")
            return
        tm.position_time_s = t
        tm.pos_ned_m = (msg.x, msg.y, msg.z)
        tm.vel_ned_m_s = (msg.vx, msg.vy, msg.vz)
        tm.position_history.append((t, tm.pos_ned_m))

    def _on_gps_raw(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        tm = self.telemetry
        tm.gps_fix = msg.fix_type
        # h_acc/v_acc (mm) are MAVLink 2 extensions: 0 when the autopilot leaves them out.
        if getattr(msg, "h_acc", 0):
            tm.gps_h_acc_m = msg.h_acc / 1000.0
        if getattr(msg, "v_acc", 0):
            tm.gps_v_acc_m = msg.v_acc / 1000.0

    def _on_ekf_status(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        self.telemetry.ekf_flags = msg.flags

    def _on_distance_sensor(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        # A downward rangefinder's reading, when it has one (quality 1: invalid).
        cm = msg.current_distance
        if (
            msg.orientation == mavlink.MAV_SENSOR_ROTATION_PITCH_270
            and getattr(msg, "signal_quality", 0) != 1
            and msg.min_distance <= cm <= msg.max_distance
        ):
            self.telemetry.rangefinder_m = cm / 100.0
            self.telemetry.rangefinder_time_s = msg.time_boot_ms / 1000.0

    def _on_extended_sys_state(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        self.telemetry.landed_state = msg.landed_state

    def _on_home_position(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        tm = self.telemetry
        tm.home = Geodetic(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        tm.home_ned_m = (msg.x, msg.y, msg.z)

    def _on_system_time(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        if msg.time_unix_usec > 0:
            self.telemetry.boot_unix_s = msg.time_unix_usec * 1e-6 - msg.time_boot_ms * 1e-3

    def _on_sys_status(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        self.telemetry.battery_remaining_pct = msg.battery_remaining

    def _on_statustext(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        tm = self.telemetry
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        tm.statustexts.append((tm.time_s, msg.severity, text.rstrip("\x00")))
        log.info("vehicle: %s", text)

    def _on_param_value(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        self.telemetry.params[name.rstrip("\x00")] = msg.param_value

    def _on_command_ack(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        self.telemetry.acks[msg.command] = msg.result

    def _on_arva_reading(self, msg: mavlink.MAVLink_message, comp: int) -> None:
        """DEBUG_FLOAT_ARRAY "ARVA" from the receiver: one reading, kept until its pose is
        known (:meth:`_resolve_readings`)."""
        if comp != ARVA_COMPID:
            return
        name = msg.name if isinstance(msg.name, str) else msg.name.decode(errors="replace")
        if name.rstrip("\x00") != "ARVA":
            return
        if not all(math.isfinite(v) for v in msg.data[:6]):
            # A corrupt reading (NaN flux) would derail the approach: drop it.
            self.bad += 1
            log.warning("ARVA reading with a non-finite value dropped: %s", msg.data[:6])
            return
        if self._repeated(msg):
            return
        tm = self.telemetry
        tm.receiver_seen = True
        tm.receiver_last_s = tm.time_s
        self._raw_readings.append((msg.time_usec / 1e6, msg))
        self._resolve_readings()

    def _repeated(self, msg: mavlink.MAVLink_message) -> bool:
        """Whether this very frame was delivered already (a link that duplicates datagrams).

        Only a repeat of the same bytes (sequence number and all) is dropped: a reading that
        is merely stamped like an earlier one is the receiver's clock going wrong, for the
        supervision to judge.
        """
        key = hash(bytes(msg.get_msgbuf()))
        if key in self._recent_readings:
            self.repeated += 1
            return True
        self._recent_readings.append(key)
        return False

    def _resolve_readings(self) -> None:
        """Turn queued readings into NED once the attitude at their time is known."""
        tm = self.telemetry
        while self._raw_readings:
            t, msg = self._raw_readings[0]
            q = tm.attitude_at(t)
            ahead = t - tm.time_s > READING_MAX_LEAD_S
            if q is None and tm.time_s - t < READING_WAIT_S and not ahead:
                return
            self._raw_readings.popleft()
            q = q or tm.attitude
            pos = tm.position_at(t) or tm.pos_ned_m or (0.0, 0.0, 0.0)
            d = msg.data
            flux_body = (float(d[1]), float(d[2]), float(d[3]))
            self.readings.append(
                ArvaReading(
                    time_s=t,
                    distance_m=float(d[0]),
                    flux_body=flux_body,
                    flux_ned=rotate(q, flux_body),
                    n_in_range=int(d[4]),
                    channel=int(d[5]),
                    pos_ned_m=pos,
                    attitude=q,
                )
            )


_Handler = Callable[[TelemetryDecoder, mavlink.MAVLink_message, int], None]
_HANDLERS: dict[str, _Handler] = {
    "HEARTBEAT": TelemetryDecoder._on_heartbeat,
    "ATTITUDE": TelemetryDecoder._on_attitude,
    "LOCAL_POSITION_NED": TelemetryDecoder._on_local_position,
    "GPS_RAW_INT": TelemetryDecoder._on_gps_raw,
    "EKF_STATUS_REPORT": TelemetryDecoder._on_ekf_status,
    "DISTANCE_SENSOR": TelemetryDecoder._on_distance_sensor,
    "EXTENDED_SYS_STATE": TelemetryDecoder._on_extended_sys_state,
    "HOME_POSITION": TelemetryDecoder._on_home_position,
    "SYS_STATUS": TelemetryDecoder._on_sys_status,
    "SYSTEM_TIME": TelemetryDecoder._on_system_time,
    "STATUSTEXT": TelemetryDecoder._on_statustext,
    "PARAM_VALUE": TelemetryDecoder._on_param_value,
    "COMMAND_ACK": TelemetryDecoder._on_command_ack,
    "DEBUG_FLOAT_ARRAY": TelemetryDecoder._on_arva_reading,
}
"""What :meth:`TelemetryDecoder.feed` does with each message type it reads."""

_FINITE: dict[str, Callable[[mavlink.MAVLink_message], bool]] = {
    # A float field is a float32: a sum of six is never more than finite can hold.
    "ATTITUDE": lambda m: math.isfinite(m.roll + m.pitch + m.yaw),
    "LOCAL_POSITION_NED": lambda m: math.isfinite(m.x + m.y + m.z + m.vx + m.vy + m.vz),
    "HOME_POSITION": lambda m: math.isfinite(m.x + m.y + m.z),
}
"""Whether the float fields the pose is made of are all finite (if not, the message is
dropped)."""


@dataclass
class PendingCommand:
    command: int
    params: tuple[float, ...]
    component: int
    sent_s: float
    attempts: int = 1
    result: int | None = None


class VehicleLink:
    """A MAVLink connection to one vehicle, its telemetry, and the flight's tlog."""

    def __init__(
        self,
        endpoint: str,
        *,
        tlog: TlogWriter | None = None,
        sysid: int | None = None,
        compid: int = COMPANION_COMPID,
        target_system: int = 1,
        signing_key: bytes | None = None,
    ) -> None:
        """``sysid``: the companion's own system id (default: the target's, as an onboard
        computer of the vehicle)."""
        os.environ["MAVLINK20"] = "1"
        said = io.StringIO()  # pymavlink prints its TCP retries ("... refused sleeping")
        try:
            with contextlib.redirect_stdout(said):
                self.conn = mavutil.mavlink_connection(
                    endpoint,
                    source_system=target_system if sysid is None else sysid,
                    source_component=compid,
                    dialect="ardupilotmega",
                    autoreconnect=True,
                )
        except Exception as exc:
            raise LinkError(f"cannot open {endpoint}: {exc}") from None
        finally:
            for line in said.getvalue().splitlines():
                log.info("opening %s: %s", endpoint, line)
        self.conn.mav.robust_parsing = True
        if signing_key is not None:
            # Sign what we send; accept only signed messages (a vehicle with signing on signs
            # everything it sends).
            self.conn.setup_signing(
                signing_key,
                sign_outgoing=True,
                initial_timestamp=signing.initial_timestamp(),
                link_id=0,
            )
            # pymavlink's own check lets a forged frame lock a stream out (StreamGuard).
            signing.StreamGuard(signing_key).install(self.conn.mav)
        self.endpoint = endpoint
        self.tlog = tlog
        self.target_system = target_system
        self.decoder = TelemetryDecoder(target_system)
        self.pending: dict[int, PendingCommand] = {}
        self.on_timesync: Callable[[int], None] | None = None
        self.bad_datagrams = 0
        self.signature_refused = 0
        """Messages dropped for their signature (a wrong key, or unsigned where we sign)."""
        try:
            self.udp = (
                UdpPeer(self.conn)
                if isinstance(self.conn, mavutil.mavudp) and not self.conn.broadcast
                else None
            )
        except OSError as exc:
            raise LinkError(f"cannot open {endpoint}: {exc.strerror or exc}") from None
        """UDP: the one address talked to (:mod:`companion.peer`); None for TCP or serial."""
        self._out: list[bytes] = []
        self._out_len = 0
        self._untimed: list[bytes] = []
        """What came and went before the vehicle's clock was known, for the tlog."""

    @property
    def telemetry(self) -> Telemetry:
        return self.decoder.telemetry

    def signing_hint(self) -> str:
        """Why the vehicle may not be heard or obeyed, if signing says so (else "")."""
        if self.signature_refused:
            return (
                f" ({self.signature_refused} messages refused for their signature: the same "
                "key on both sides?)"
            )
        signing = self.conn.mav.signing
        if signing.secret_key is None and signing.sig_count:
            return " (the vehicle signs its messages and may obey only signed ones: --sign-key)"
        return ""

    @property
    def readings(self) -> deque[ArvaReading]:
        return self.decoder.readings

    @property
    def received(self) -> int:
        return self.decoder.received

    @property
    def bad(self) -> int:
        """Messages dropped: unparseable bytes, and readings with impossible values."""
        return self.bad_datagrams + self.decoder.bad

    # --- io ------------------------------------------------------------------------------------

    def fileno(self) -> int:
        return int(self.conn.fd) if getattr(self.conn, "fd", None) is not None else -1

    def _log(self, raw: bytes) -> None:
        """Write to the tlog on the vehicle's clock.

        Until a message has carried that clock there is no time to stamp with: what comes and
        goes before (heartbeats, the stream requests and their answers, parameters) is held and
        written at the first time the vehicle gives, so that the log never starts at 0 s and
        then jumps to the vehicle's uptime.
        """
        if self.tlog is None:
            return
        if not self.telemetry.clock_known and len(self._untimed) < UNTIMED_LOG_MAX:
            self._untimed.append(raw)
            return
        self._write_untimed()
        self.tlog.write(int(self.telemetry.time_s * 1e6), raw)

    def _write_untimed(self) -> None:
        if self.tlog is not None and self._untimed:
            stamp = int(self.telemetry.time_s * 1e6)
            for raw in self._untimed:
                self.tlog.write(stamp, raw)
        self._untimed.clear()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Queue a message for ``flush`` (one datagram per tick, not one per message)."""
        mav = self.conn.mav
        raw = encode_frame(msg, mav)
        mav.seq = (mav.seq + 1) % 256
        self._log(bytes(raw))
        if self._out_len + len(raw) > DATAGRAM_BYTES:
            self.flush()
        self._out.append(raw)
        self._out_len += len(raw)

    def flush(self) -> None:
        if self._out:
            data = b"".join(self._out)
            if self.udp is not None:
                self.udp.send(data)
            else:
                self.conn.write(data)
            self._out.clear()
            self._out_len = 0

    def poll(self, timeout_s: float) -> int:
        """Send what is queued, wait up to ``timeout_s`` (wall) for traffic, handle it all."""
        self.flush()
        if self.udp is not None:
            return self._poll_udp(timeout_s)
        n = 0
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        while msg is not None:
            self._handle(msg)
            n += 1
            msg = self.conn.recv_match(blocking=False)
        return n

    def _poll_udp(self, timeout_s: float) -> int:
        """Each datagram of the peer parsed whole, from a clean parser, knowing its sender."""
        udp = self.udp
        assert udp is not None
        n = 0
        if not udp.wait(timeout_s):
            return 0
        mav = self.conn.mav
        for addr, data in udp.receive():
            for msg in parse_datagram(mav, data)[0]:
                if (
                    udp.peer is None
                    and msg.get_srcSystem() == self.target_system
                    and msg.get_srcComponent() == AUTOPILOT_COMPID
                    and msg.get_type() != "BAD_DATA"
                ):
                    udp.lock(addr)
                self._handle(msg)
                n += 1
        return n

    def close(self) -> None:
        self.flush()
        self._write_untimed()
        if self.udp is not None and self.udp.foreign:
            log.warning(
                "%d datagrams from addresses other than the vehicle's were ignored",
                self.udp.foreign,
            )
        if self.bad:
            log.warning("%d frames or messages from the vehicle could not be read", self.bad)
        self.conn.close()

    # --- incoming ------------------------------------------------------------------------------

    def _handle(self, msg: mavlink.MAVLink_message) -> None:
        if msg.get_type() == "BAD_DATA":
            self.bad_datagrams += 1
            if "signature" in str(getattr(msg, "reason", "")):
                self.signature_refused += 1
            return
        if not self.decoder.feed(msg):
            return
        self._log(bytes(msg.get_msgbuf()))
        mtype = msg.get_type()
        if mtype == "COMMAND_ACK":
            pending = self.pending.get(msg.command)
            if pending is not None and pending.component == msg.get_srcComponent():
                pending.result = msg.result
        elif mtype == "TIMESYNC" and msg.tc1 == 0 and self.on_timesync is not None:
            self.on_timesync(msg.ts1)

    # --- outgoing ------------------------------------------------------------------------------

    def heartbeat(self) -> None:
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        )

    def timesync_reply(self, ts1: int) -> None:
        # tc1 = 0 would make the answer a request: our clock starts at 0, so never send 0.
        self.send(mavlink.MAVLink_timesync_message(max(1, int(self.telemetry.time_s * 1e9)), ts1))

    def command(self, command: int, *params: float, component: int = AUTOPILOT_COMPID) -> None:
        """Send a COMMAND_LONG; ``command_result`` tells its fate, ``retry_commands`` re-sends."""
        p = tuple(params) + (0.0,) * (7 - len(params))
        self.pending[command] = PendingCommand(command, p, component, self.telemetry.time_s)
        self.telemetry.acks.pop(command, None)
        self._send_command(self.pending[command], 0)

    def send_command(self, command: int, *params: float, component: int = AUTOPILOT_COMPID) -> None:
        """Send a COMMAND_LONG once, untracked (its answer is not awaited)."""
        p = tuple(params) + (0.0,) * (7 - len(params))
        self._send_command(PendingCommand(command, p, component, self.telemetry.time_s), 0)

    def _send_command(self, pc: PendingCommand, confirmation: int) -> None:
        self.send(
            mavlink.MAVLink_command_long_message(
                self.target_system, pc.component, pc.command, confirmation, *pc.params
            )
        )

    def command_result(self, command: int) -> int | None:
        """MAV_RESULT of the latest such command; None while unanswered; :data:`NOT_ANSWERED`
        once every attempt went unanswered."""
        pc = self.pending.get(command)
        if pc is None:
            return None
        if pc.result is not None:
            return pc.result
        if pc.attempts >= COMMAND_ATTEMPTS and self.telemetry.time_s - pc.sent_s > COMMAND_RETRY_S:
            return NOT_ANSWERED
        return None

    def retry_commands(self) -> None:
        now = self.telemetry.time_s
        for pc in self.pending.values():
            if (
                pc.result is None
                and pc.attempts < COMMAND_ATTEMPTS
                and now - pc.sent_s > COMMAND_RETRY_S
            ):
                pc.attempts += 1
                pc.sent_s = now
                self._send_command(pc, pc.attempts - 1)

    def set_mode(self, mode: int) -> None:
        self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def request_interval(self, msg_id: int, hz: float) -> None:
        self.send(
            mavlink.MAVLink_command_long_message(
                self.target_system,
                AUTOPILOT_COMPID,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                msg_id,
                1e6 / hz,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def request_message(self, msg_id: int) -> None:
        self.send(
            mavlink.MAVLink_command_long_message(
                self.target_system,
                AUTOPILOT_COMPID,
                mavlink.MAV_CMD_REQUEST_MESSAGE,
                0,
                msg_id,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def request_parameters(self) -> None:
        self.send(mavlink.MAVLink_param_request_list_message(self.target_system, AUTOPILOT_COMPID))

    def setpoint(self, pos: Vec3, vel: Vec3, acc: Vec3, yaw_rad: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED with position, velocity, acceleration and yaw."""
        self.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                int(self.telemetry.time_s * 1000),
                self.target_system,
                AUTOPILOT_COMPID,
                mavlink.MAV_FRAME_LOCAL_NED,
                SETPOINT_MASK,
                *pos,
                *vel,
                *acc,
                yaw_rad,
                0.0,
            )
        )

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.send(mavlink.MAVLink_statustext_message(severity, text.encode()[:50]))
