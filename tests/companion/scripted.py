"""A scripted vehicle for the companion's tests: it plays the autopilot and the ARVA over UDP.

:class:`ScriptedVehicle` is a pymavlink peer (``udpout`` to the companion's ``udpin`` socket)
that sends what an ArduCopter and its ARVA peripheral (component 158) would: heartbeat,
attitude, local position, GPS, home, extended state, the ARVA's ``DEBUG_FLOAT_ARRAY``, and the
answers to commands. Its "physics" is a script: by default the vehicle is exactly where the
last setpoint put it, climbs on a take-off, descends and disarms in LAND, flies home and lands
in RTL; its receiver sends a "no signal" reading every second when it has nothing else to say.
Every wait is for a message, bounded by a wall-clock timeout; the time of the flight is the
vehicle's, in the messages.

:func:`fly` drives a :class:`~companion.mission.Mission` on the vehicle's clock: one vehicle
step (telemetry at ``t``), one ``Mission.tick(t)``, then everything the companion sent is read
back, tick after tick.
"""

import dataclasses
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic
from companion.config import SearchConfig, parse_search_config
from companion.mission import Mission, Phase
from companion.vehicle import VehicleLink
from sitl.arva import ArvaReading as SitlReading
from sitl.arva import ArvaReceiver
from sitl.peripheral import ArvaPeripheral
from sitl.world import ArvaSettings, Transmitter

HOME = Geodetic(47.4210, 10.9850, 2600.0)
SMALL_AREA = [[10.0, -40.0], [10.0, 40.0], [60.0, 40.0], [60.0, -40.0]]
WIDE_AREA = [[10.0, -60.0], [10.0, 60.0], [80.0, 60.0], [80.0, -60.0]]
STABILIZE, GUIDED, RTL, LAND = 0, 4, 6, 9
CLIMB_M_S = 2.0
LAND_M_S = 1.0
RTL_M_S = 5.0
WAIT_S = 5.0
"""Wall-clock bound of every wait for a message (loopback UDP delivers in microseconds)."""

Vec3 = tuple[float, float, float]
Readings = Callable[[float, Vec3, list[list[float]]], list[SitlReading]]
"""(t_s, pos_ned_m, body→NED rotation) → the ARVA readings taken at that pose."""
Answer = Callable[[mavlink.MAVLink_message], int | None]
"""A COMMAND_LONG → the MAV_RESULT to answer, or None for no answer at all."""


def rotation(roll: float, pitch: float, yaw: float) -> list[list[float]]:
    """Body (FRD) → NED for Z-Y-X Euler angles, radians, written out element by element."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]


@dataclass
class Received:
    """A message the companion sent, with the vehicle time it arrived at."""

    t_s: float
    msg: mavlink.MAVLink_message


@dataclass
class ScriptedVehicle:
    """The vehicle's side of the link; see the module doc.

    ``port``: the companion's UDP port; ``link``: the companion's VehicleLink, when this
    vehicle should also pump it (:meth:`deliver`; not when a runner polls it in its own loop).
    """

    port: int
    link: VehicleLink | None = None
    sysid: int = 1
    home: Geodetic | None = HOME
    gps_fix: int = 3
    receiver: bool = True
    """Whether the ARVA receiver (component 158) is on the network: heartbeats, readings."""
    mode: int = STABILIZE
    armed: bool = False
    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)
    vel_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    euler_rad: Vec3 = (0.0, 0.0, 0.0)
    landed_state: int = mavlink.MAV_LANDED_STATE_ON_GROUND
    follow_setpoints: bool = True
    battery_pct: int | None = None
    """Battery remaining in SYS_STATUS (None: no SYS_STATUS sent)."""
    reading_clock_offset_s: float = 0.0
    """Added to the ARVA readings' time stamps (a receiver on a clock of its own)."""
    ekf_flags: int | None = None
    """EKF_STATUS_REPORT's flags (None: ArduCopter's, 831 with a GPS fix, 167 without)."""
    mute: bool = False
    """Nothing the vehicle sends arrives (a downlink outage); it still hears the companion."""
    readings: Readings | None = None
    answers: dict[int, Answer] = field(default_factory=dict)
    """Per command, how to answer it (overrides the default autopilot behaviour)."""
    time_s: float = 0.0
    boot_unix_s: float | None = None
    """When this vehicle booted, for SYSTEM_TIME at 1 Hz (None: no SYSTEM_TIME sent)."""
    received: list[Received] = field(default_factory=list)
    climb_to_d: float | None = None
    sent_count: int = 0
    """Messages sent from ``sysid`` (what the companion's link counts as received)."""

    def __post_init__(self) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{self.port}",
            source_system=self.sysid,
            source_component=mavlink.MAV_COMP_ID_AUTOPILOT1,
            dialect="ardupilotmega",
        )
        self.conn.mav.robust_parsing = True
        self._encoders: dict[tuple[int, int], mavlink.MAVLink] = {}
        self._last_slow_s = -math.inf
        self._last_reading_s = -math.inf

    @classmethod
    def on(cls, link: VehicleLink, **kwargs: Any) -> "ScriptedVehicle":
        """A vehicle for this link, which it also pumps."""
        return cls(int(link.conn.port.getsockname()[1]), link, **kwargs)

    def close(self) -> None:
        self.conn.close()

    # --- sending -----------------------------------------------------------------------

    @property
    def time_ms(self) -> int:
        return round(self.time_s * 1000.0)

    def send(
        self,
        msg: mavlink.MAVLink_message,
        component: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        sysid: int | None = None,
    ) -> None:
        sysid = self.sysid if sysid is None else sysid
        key = (sysid, component)
        mav = self._encoders.get(key)
        if mav is None:
            mav = self._encoders[key] = mavlink.MAVLink(
                None, srcSystem=sysid, srcComponent=component
            )
        raw = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        if self.mute:
            return
        self.conn.write(raw)
        if sysid == self.sysid:
            self.sent_count += 1

    def heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                base,
                self.mode,
                mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY,
                3,
            )
        )

    def attitude(self) -> None:
        r, p, y = self.euler_rad
        self.send(mavlink.MAVLink_attitude_message(self.time_ms, r, p, y, 0.0, 0.0, 0.0))

    def local_position(self) -> None:
        self.send(
            mavlink.MAVLink_local_position_ned_message(
                self.time_ms, *self.pos_ned_m, *self.vel_ned_m_s
            )
        )

    def slow_telemetry(self) -> None:
        """What ArduCopter streams at about 1 Hz: heartbeat, GPS, home, landed state; and the
        ARVA receiver's heartbeat (unless ``receiver`` is False)."""
        self.heartbeat()
        if self.receiver:
            self.send(
                mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
                ),
                component=mavlink.MAV_COMP_ID_PERIPHERAL,
            )
        self.send(
            mavlink.MAVLink_gps_raw_int_message(
                self.time_ms * 1000, self.gps_fix, 474210000, 109850000, 2600000, 80, 120, 0, 0, 12
            )
        )
        if self.home is not None:
            self.home_position()
        flags = self.ekf_flags if self.ekf_flags is not None else 831 if self.gps_fix >= 3 else 167
        self.send(mavlink.MAVLink_ekf_status_report_message(flags, 0.02, 0.02, 0.02, 0.01, 0.0))
        self.send(
            mavlink.MAVLink_extended_sys_state_message(
                mavlink.MAV_VTOL_STATE_UNDEFINED, self.landed_state
            )
        )
        if self.boot_unix_s is not None:
            unix_us = round((self.boot_unix_s + self.time_s) * 1e6)
            self.send(mavlink.MAVLink_system_time_message(unix_us, self.time_ms))
        if self.battery_pct is not None:
            self.send(
                mavlink.MAVLink_sys_status_message(
                    0, 0, 0, 500, 15800, 1000, self.battery_pct, 0, 0, 0, 0, 0, 0
                )
            )

    def home_position(self) -> None:
        assert self.home is not None
        self.send(
            mavlink.MAVLink_home_position_message(
                round(self.home.lat_deg * 1e7),
                round(self.home.lon_deg * 1e7),
                round(self.home.alt_m * 1e3),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
            )
        )

    def arva(self, reading: SitlReading) -> None:
        """Publish one reading as the ARVA peripheral does."""
        self.send(ArvaPeripheral.message(reading), component=mavlink.MAV_COMP_ID_PERIPHERAL)

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_CRITICAL) -> None:
        self.send(mavlink.MAVLink_statustext_message(severity, text.encode()))

    def ack(self, command: int, result: int, component: int = 1) -> None:
        self.send(mavlink.MAVLink_command_ack_message(command, result), component=component)

    def timesync_request(self) -> None:
        self.send(mavlink.MAVLink_timesync_message(0, round(self.time_s * 1e9)))

    # --- one step of the vehicle -------------------------------------------------------

    def step(self, t_s: float, *, deliver: bool = True) -> None:
        """Advance the scripted vehicle to vehicle time ``t_s`` and send its telemetry."""
        dt = t_s - self.time_s
        self.time_s = t_s
        self._move(dt)
        if t_s - self._last_slow_s >= 1.0:
            self._last_slow_s = t_s
            self.slow_telemetry()
        self.attitude()
        self.local_position()
        if self.receiver:
            got = []
            if self.readings is not None:
                got = self.readings(t_s, self.pos_ned_m, rotation(*self.euler_rad))
            if not got and t_s - self._last_reading_s >= 1.0:
                got = [SitlReading(t_s, -1.0, (0.0, 0.0, 0.0), 0, -1)]
            for r in got:
                off = self.reading_clock_offset_s
                self.arva(SitlReading(r.time_s + off, *dataclasses.astuple(r)[1:]))
                self._last_reading_s = t_s
        if deliver:
            self.deliver()

    def _move(self, dt: float) -> None:
        n, e, d = self.pos_ned_m
        if self.climb_to_d is not None:
            d = max(self.climb_to_d, d - CLIMB_M_S * dt)
            self.vel_ned_m_s = (0.0, 0.0, -CLIMB_M_S if d > self.climb_to_d else 0.0)
            if d <= self.climb_to_d:
                self.climb_to_d = None
            self.pos_ned_m = (n, e, d)
        elif self.mode == RTL and self.armed and math.hypot(n, e) > 0.5:
            k = min(1.0, RTL_M_S * dt / math.hypot(n, e))
            self.pos_ned_m = (n - k * n, e - k * e, d)
            self.vel_ned_m_s = (-k * n / dt if dt else 0.0, -k * e / dt if dt else 0.0, 0.0)
        elif self.mode in (LAND, RTL) and self.armed:
            d = min(0.0, d + LAND_M_S * dt)
            self.vel_ned_m_s = (0.0, 0.0, LAND_M_S if d < 0.0 else 0.0)
            self.pos_ned_m = (n, e, d)
            if d >= 0.0:
                self.armed = False
                self.landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND

    def deliver(self) -> None:
        """Pump the companion's link until it has handled everything sent so far."""
        link = self.link
        assert link is not None, "this vehicle does not pump the link"
        deadline = time.monotonic() + WAIT_S
        while link.received < self.sent_count:
            link.poll(0.5)
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"the link handled {link.received} of {self.sent_count} messages"
                )

    # --- what the companion sent -------------------------------------------------------

    def receive(self, timeout_s: float = 0.0) -> list[Received]:
        """Read and answer what the companion sent (flushing its link first, if pumped)."""
        if self.link is not None:
            self.link.flush()
        out = []
        msg = self.conn.recv_match(blocking=timeout_s > 0, timeout=timeout_s or None)
        while msg is not None:
            if msg.get_type() != "BAD_DATA":
                item = Received(self.time_s, msg)
                out.append(item)
                self.received.append(item)
                self._answer(msg)
            msg = self.conn.recv_match(blocking=False)
        return out

    def _answer(self, msg: mavlink.MAVLink_message) -> None:
        mtype = msg.get_type()
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if self.follow_setpoints and self.mode == GUIDED and self.climb_to_d is None:
                self.pos_ned_m = (msg.x, msg.y, msg.z)
                self.vel_ned_m_s = (msg.vx, msg.vy, msg.vz)
                r, p, _ = self.euler_rad
                self.euler_rad = (r, p, msg.yaw)
                self.landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
            return
        if mtype != "COMMAND_LONG":
            return
        if msg.command in self.answers:
            result = self.answers[msg.command](msg)
        else:
            result = self._default_answer(msg)
        if result is not None:
            self.ack(msg.command, result, component=msg.target_component)

    def _default_answer(self, msg: mavlink.MAVLink_message) -> int | None:
        cmd = msg.command
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            self.mode = int(msg.param2)
        elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not (self.armed and self.mode == GUIDED):
                return mavlink.MAV_RESULT_FAILED
            self.climb_to_d = self.pos_ned_m[2] - msg.param7
            self.landed_state = mavlink.MAV_LANDED_STATE_TAKEOFF
        return mavlink.MAV_RESULT_ACCEPTED

    # --- reading the record --------------------------------------------------------------

    def of_type(self, mtype: str) -> list[Received]:
        return [r for r in self.received if r.msg.get_type() == mtype]

    def commands(self, command: int | None = None) -> list[Received]:
        return [r for r in self.of_type("COMMAND_LONG") if command in (None, r.msg.command)]

    def setpoints(self) -> list[Received]:
        return self.of_type("SET_POSITION_TARGET_LOCAL_NED")


class Pulses:
    """Scripted ARVA readings: one every ``period_s``, the distance a function of time.

    ``distance(t)`` gives the distance reported at vehicle time ``t`` (None: nothing heard);
    the flux axis is fixed in the body frame.
    """

    def __init__(
        self,
        distance: Callable[[float], float | None],
        flux_body: Vec3 = (1.0, 0.0, 0.0),
        channel: int = 1,
        period_s: float = 0.9,
    ) -> None:
        self.distance = distance
        self.flux_body = flux_body
        self.channel = channel
        self.period_s = period_s
        self.next_s = -math.inf
        self.times: list[float] = []

    @classmethod
    def of(cls, distances: list[float], start_s: float, **kwargs: Any) -> "Pulses":
        """These distances, one a pulse from ``start_s`` on, then silence."""
        left = list(distances)
        pulses = cls(lambda t: left.pop(0) if left else None, **kwargs)
        pulses.next_s = start_s
        return pulses

    def __call__(self, t: float, pos: Vec3, r: list[list[float]]) -> list[SitlReading]:
        if t < self.next_s - 1e-9:
            return []
        self.next_s = t + self.period_s
        d = self.distance(t)
        if d is None:
            return []
        self.times.append(t)
        return [SitlReading(t, d, self.flux_body, 1, self.channel)]


def with_receiver(vehicle: ScriptedVehicle, receiver: ArvaReceiver) -> None:
    """Take ARVA readings from the simulator's receiver model; MAV_CMD_USER_1 marks on it."""
    vehicle.readings = receiver.update

    def mark(msg: mavlink.MAVLink_message) -> int:
        ok = receiver.mark(int(msg.param1))
        return mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED

    vehicle.answers[mavlink.MAV_CMD_USER_1] = mark


class LockstepPeer:
    """The vehicle in lockstep with a companion's runner, from a thread.

    Each frame: the vehicle's telemetry at ``t``, then a TIMESYNC request; the next frame only
    once the companion has answered it (as the bundled SITL's ``--lockstep`` does). Stops when
    told to, or when the companion stops answering.
    """

    def __init__(self, vehicle: ScriptedVehicle, period_s: float) -> None:
        self.vehicle = vehicle
        self.period_s = period_s
        self.frames = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "LockstepPeer":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=WAIT_S + 1.0)

    def _run(self) -> None:
        v = self.vehicle
        while not self._stop.is_set():
            t = (self.frames + 1) * self.period_s
            v.step(t, deliver=False)
            v.timesync_request()
            ts1 = round(t * 1e9)
            deadline = time.monotonic() + WAIT_S
            while not self._answered(ts1):
                if self._stop.is_set() or time.monotonic() > deadline:
                    return
            self.frames += 1

    def _answered(self, ts1: int) -> bool:
        got = self.vehicle.receive(timeout_s=0.05)
        return any(
            r.msg.get_type() == "TIMESYNC" and r.msg.tc1 != 0 and r.msg.ts1 == ts1 for r in got
        )


def fly(
    mission: Mission,
    vehicle: ScriptedVehicle,
    until: Callable[[Mission], bool] | None,
    *,
    max_s: float = 600.0,
) -> float:
    """Tick the mission on the vehicle's clock until ``until(mission)``; the time it held.

    Without ``until``, ticks for ``max_s`` of vehicle time. With it, raises AssertionError
    naming the phase when ``max_s`` pass first.
    """
    period = mission.period_s
    k = round(vehicle.time_s / period)
    end = vehicle.time_s + max_s
    while True:
        k += 1
        t = k * period
        vehicle.step(t)
        mission.tick(t)
        vehicle.receive()
        if until is not None and until(mission):
            return t
        if t >= end - 1e-9:
            if until is None:
                return t
            raise AssertionError(f"still in {mission.phase.value} after {max_s:.0f} s")


def in_phase(*phases: Phase) -> Callable[[Mission], bool]:
    return lambda m: m.phase in phases


def phases(mission: Mission) -> list[str]:
    """The phases the mission went through, in order (its first one included)."""
    out = [t[1] for t in mission.record.transitions[:1]]
    return out + [t[2] for t in mission.record.transitions]


def transition(mission: Mission, to: Phase) -> tuple[float, str, str, str]:
    """The first transition into ``to``: (time, from, to, why)."""
    return next(t for t in mission.record.transitions if t[2] == to.value)


@dataclass
class Flight:
    """A mission flown to its end over buried transmitters (the sockets already closed)."""

    config: SearchConfig
    mission: Mission
    vehicle: ScriptedVehicle
    receiver: ArvaReceiver
    transmitters: list[Transmitter]

    def at(self, phase: Phase) -> float:
        return transition(self.mission, phase)[0]


def buried(
    ne_m: tuple[float, float],
    depth_m: float,
    moment: tuple[float, float, float],
    ground_down: Callable[[float, float], float] = lambda n, e: 0.0,
    channel: int = 3,
) -> Transmitter:
    m = np.array(moment, dtype=float)
    m /= np.linalg.norm(m)
    down = ground_down(*ne_m) + depth_m
    return Transmitter(channel, (*ne_m, down), tuple(m.tolist()), depth_m, 0.9, 0.3)


def fly_over(cfg: SearchConfig, transmitters: list[Transmitter], seed: int = 1) -> Flight:
    receiver = ArvaReceiver(transmitters, ArvaSettings(), np.random.default_rng(seed))
    link = VehicleLink("udpin:127.0.0.1:0")
    vehicle = ScriptedVehicle.on(link)
    try:
        with_receiver(vehicle, receiver)
        mission = Mission(cfg, link)
        fly(mission, vehicle, lambda m: m.done, max_s=900.0)
    finally:
        vehicle.close()
        link.close()
    return Flight(cfg, mission, vehicle, receiver, transmitters)


def search_config(
    area: list[list[float]] = SMALL_AREA, expected: int = 2, **sections: Any
) -> SearchConfig:
    """A search over ``area`` (north, east metres from home); sections override defaults."""
    data: dict[str, Any] = {"area": {"corners_ne_m": area}, "victims": {"expected": expected}}
    for key, value in sections.items():
        data.setdefault(key, {}).update(value)
    return parse_search_config(data)
