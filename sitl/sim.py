"""The simulator process: the vehicle, its ARVA peripheral and its MAVLink links, in one loop.

The loop runs in I/O frames of 1/50 s of simulation time: read every link and handle what
arrived, advance the vehicle eight physics ticks, take ARVA readings, send the telemetry that
is due. Pacing against the wall clock (``speedup``) and lockstep with a companion live here
and nowhere else; the models below never see the wall clock.

Lockstep: the simulator waits, at the end of every frame, for the companion to answer a
TIMESYNC request stamped with the frame's simulation time. Everything the companion sent
before that answer is handled before the next frame, so a run depends only on its seed.
"""

import logging
import math
import pathlib
import selectors
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import ned_from_geodetic, signing
from avalanche.geodesy import Geodetic
from sitl.arva import ArvaReceiver
from sitl.autopilot import guided
from sitl.autopilot.core import FORCE_ARM_MAGIC, FORCE_DISARM_MAGIC
from sitl.autopilot.modes import ACCEPTED, CommandResult, Mode, Outcome, Severity
from sitl.clock import Pacer
from sitl.errors import SitlError
from sitl.linkfaults import NO_FAULTS, FaultStats, FaultyChannel, LinkFaults
from sitl.mavlink_io import EndpointSpec, Link, LinkFaultChannels, open_endpoint
from sitl.mission_protocol import MissionProtocol
from sitl.navlog import NavErrorLog
from sitl.param_protocol import ParamProtocol
from sitl.peripheral import COMPONENT_ID as ARVA_COMPONENT
from sitl.peripheral import ArvaPeripheral
from sitl.routing import Router
from sitl.telemetry import Telemetry
from sitl.vehicle import NoiseModel, Vehicle
from sitl.world import World

log = logging.getLogger(__name__)

FRAME_RATE_HZ = 50
AUTOPILOT_COMPONENT = 1
LOCKSTEP_RESEND_S = 0.2
LOCKSTEP_PATIENCE_S = 30.0

# Default streams of every link, Hz (ArduPilot's SRn defaults for a SITL, roughly).
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 4.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 4.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 4.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 2.0,
    mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.2,
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: 4.0,
}

# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM_*), as ArduPilot files its messages.
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_SYSTEM_TIME,
        mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    ),
}


@dataclass(frozen=True)
class SimOptions:
    """How to run: links, pacing, identity."""

    outs: tuple[EndpointSpec, ...]
    seed: int = 1
    speedup: float = 1.0
    """Simulation seconds per wall second; ``math.inf`` runs as fast as the CPU allows."""
    lockstep: bool = False
    lockstep_hz: float = FRAME_RATE_HZ
    """How often the lockstep peer is waited for (the companion's control rate)."""
    lockstep_patience_s: float = LOCKSTEP_PATIENCE_S
    """Wall seconds without a TIMESYNC answer before a lockstep SITL gives up."""
    sysid: int = 1
    nav_log: pathlib.Path | None = None
    """Where to write the navigation error each second (:mod:`sitl.navlog`), or nowhere."""
    signing_key: bytes | None = None
    """MAVLink 2 signing on every link (``--sign-key``), or none."""
    link_faults: LinkFaults = NO_FAULTS
    """Loss, latency, outage and duplicates on every datagram link (:mod:`sitl.linkfaults`)."""


class Simulation:
    """One vehicle in one world, on MAVLink."""

    def __init__(self, world: World, options: SimOptions) -> None:
        self.world = world
        self.options = options
        rng = np.random.default_rng(options.seed)
        vehicle_rng, arva_rng = rng.spawn(2)
        noise = NoiseModel.of(world.wind, world.gps, world.estimator)
        self.vehicle = Vehicle(
            terrain=world.terrain, home_alt_m=world.home.alt_m, rng=vehicle_rng, noise=noise
        )
        self.params = self.vehicle.params
        self.params.set("SYSID_THISMAV", options.sysid)
        self.autopilot = self.vehicle.autopilot
        self.arva = ArvaPeripheral(ArvaReceiver(world.transmitters, world.arva, arva_rng))
        self.telemetry = Telemetry(self.vehicle, world.home, boot_unix_us=int(time.time() * 1e6))
        self.frame_ticks = self.vehicle.clock.divisor(FRAME_RATE_HZ, "I/O frame rate")
        self.lockstep_ticks = self.vehicle.clock.divisor(options.lockstep_hz, "--lockstep-rate")
        if self.lockstep_ticks % self.frame_ticks:
            raise SitlError(
                f"--lockstep-rate: {options.lockstep_hz:g} Hz does not divide "
                f"the {FRAME_RATE_HZ} Hz frame rate"
            )
        self.links: list[Link] = []
        self._closed_links: list[Link] = []
        """Kept after closing: the CLI reports their counts then."""
        self.pacer: Pacer | None = None
        """Paced runs: the wall-clock schedule (None in lockstep or unpaced)."""
        self.nav_log: NavErrorLog | None = None
        self._open_links()
        self._inject_faults(options.link_faults, rng.spawn(1)[0])
        self.router = Router(options.sysid, frozenset({AUTOPILOT_COMPONENT, ARVA_COMPONENT}))
        self.selector = selectors.DefaultSelector()
        if options.nav_log is not None:
            self.nav_log = NavErrorLog(options.nav_log)
        self._nav_log_ticks = self.vehicle.clock.divisor(1.0, "navigation log rate")
        self.builders = self._message_builders()
        self.param_protocol = ParamProtocol(self.params, self.autopilot.say, self._broadcast)
        self.mission_protocol = MissionProtocol(
            world.home, self.autopilot, lambda: self.vehicle.time_s
        )
        self.handlers = self._message_handlers()
        self.lockstep_reply_ns: int | None = None
        self.unhandled = 0
        self._should_stop: Callable[[], bool] = lambda: False
        self._rejected_at = -math.inf
        """When a rejected setpoint was last announced (sim s): at most one a second."""
        self._last_home_sent: tuple[float, float, float] | None = None

    def _open_links(self) -> None:
        """A link on every ``--out`` endpoint, each with the default streams; none left open
        if one fails."""
        options = self.options
        key = options.signing_key
        # One replay state for all links: a frame signed for one is refused when replayed to
        # another.
        guard = signing.StreamGuard(key) if key is not None else None
        try:
            for i, spec in enumerate(options.outs):
                self.links.append(
                    Link(open_endpoint(spec), options.sysid, key, link_id=i, guard=guard)
                )
        except Exception:
            self.close()
            raise
        for link in self.links:
            self._default_streams(link)

    def _message_builders(self) -> dict[int, Callable[[], mavlink.MAVLink_message | None]]:
        """The telemetry message of each id the streams (and requests) send."""
        tm = self.telemetry
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: tm.heartbeat,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: tm.sys_status,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: tm.gps_raw_int,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: tm.global_position_int,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: tm.local_position_ned,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: tm.attitude,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: tm.vfr_hud,
            mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: tm.battery_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: tm.extended_sys_state,
            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: tm.system_time,
            mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: tm.position_target_local_ned,
            mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT: tm.ekf_status_report,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: tm.home_position,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: tm.autopilot_version,
            mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR: tm.distance_sensor,
        }

    def _message_handlers(self) -> dict[str, Callable[[Link, mavlink.MAVLink_message], None]]:
        """What each message type received does. Messages addressed to a system and
        component are handled only when they are ours."""
        pp, mp = self.param_protocol, self.mission_protocol
        return {
            "HEARTBEAT": self._on_heartbeat,
            "TIMESYNC": self._on_timesync,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._addressed(self._on_set_position_target),
            "SET_POSITION_TARGET_GLOBAL_INT": self._addressed(self._on_set_position_target),
            "PARAM_REQUEST_LIST": self._addressed(pp.on_request_list),
            "PARAM_REQUEST_READ": self._addressed(pp.on_request_read),
            "PARAM_SET": self._addressed(pp.on_set),
            "MISSION_REQUEST_LIST": self._addressed(mp.on_request_list),
            "MISSION_COUNT": self._addressed(mp.on_count),
            "MISSION_ITEM_INT": self._addressed(mp.on_item),
            "MISSION_ITEM": self._addressed(mp.on_item),
            "MISSION_REQUEST_INT": self._addressed(mp.on_request),
            "MISSION_REQUEST": self._addressed(mp.on_request),
            "MISSION_CLEAR_ALL": self._addressed(mp.on_clear_all),
            "REQUEST_DATA_STREAM": self._addressed(self._on_request_data_stream),
            "FILE_TRANSFER_PROTOCOL": self._addressed(self._on_ftp),
        }

    def _inject_faults(self, faults: LinkFaults, rng: np.random.Generator) -> None:
        """Put the link faults between the vehicle and every datagram link, both ways."""
        if not faults.active:
            return
        links = [link for link in self.links if not link.endpoint.stream]
        for link, (tx_rng, rx_rng) in zip(links, (rng.spawn(2) for _ in links), strict=True):
            link.faults = LinkFaultChannels(
                FaultyChannel(faults, tx_rng),
                FaultyChannel(faults, rx_rng),
                clock=lambda: self.vehicle.time_s,
                exempt_timesync=self.options.lockstep,
            )

    @property
    def fault_stats(self) -> FaultStats:
        """Datagrams through the injected link faults (both ways, every link), and their fate."""
        stats = FaultStats()
        for link in self.links + self._closed_links:
            if link.faults is not None:
                stats.add(link.faults.tx)
                stats.add(link.faults.rx)
        return stats

    # --- lifecycle -------------------------------------------------------------------------

    def close(self) -> None:
        if self.nav_log is not None:
            self.nav_log.close()
        for link in self.links:
            link.close()
        self._closed_links += self.links
        self.links = []

    @property
    def bad_datagrams(self) -> int:
        return sum(link.stats.bad for link in self.links + self._closed_links)

    @property
    def foreign_datagrams(self) -> int:
        """Datagrams to a udpout link from an address other than its peer's, ignored."""
        links = self.links + self._closed_links
        return sum(getattr(link.endpoint, "foreign", 0) for link in links)

    def run(
        self, duration_s: float = math.inf, should_stop: Callable[[], bool] = lambda: False
    ) -> None:
        """Run until ``duration_s`` of simulation time has passed or ``should_stop()``."""
        for link in self.links:
            for sock in link.endpoint.sockets():
                self.selector.register(sock, selectors.EVENT_READ)
        try:
            self._loop(duration_s, should_stop)
        finally:
            self.selector.close()

    def _loop(self, duration_s: float, should_stop: Callable[[], bool]) -> None:
        clock = self.vehicle.clock
        end_tick = math.inf if math.isinf(duration_s) else clock.ticks(duration_s)
        speedup = self.options.speedup
        frame_s = self.frame_ticks * clock.dt_s
        pacer = (
            Pacer.for_frames(speedup, frame_s, time.monotonic(), clock.time_s)
            if math.isfinite(speedup)
            else None
        )
        self.pacer = pacer
        self._should_stop = should_stop
        if self.options.lockstep:
            self._lockstep_handshake()
        while clock.tick < end_tick and not should_stop():
            self._poll()
            self.vehicle.advance(self.frame_ticks)
            self._sense()
            self._send_due()
            if self.options.lockstep:
                # The peer reads nothing before the frame's TIMESYNC: send it all at once then.
                if clock.tick % self.lockstep_ticks == 0:
                    self._lockstep_wait()
                continue
            self._flush()
            if pacer is not None:
                self._wait_until_due(pacer)

    def _wait_until_due(self, pacer: Pacer) -> None:
        """Wait for the next frame's wall-clock time, reading input as it comes.

        Input is handled at this frame's simulation time, as the next frame's start would
        handle it, and never brings that frame forward: a peer that talks often (a companion
        answering every frame, a flood of 20,000 messages a second) must not run the
        simulation ahead of its pace (the flood ran it at 29x instead of 1x).
        """
        clock = self.vehicle.clock
        while (delay := pacer.delay_s(time.monotonic(), clock.time_s)) > 0:
            if not self.selector.get_map():
                time.sleep(delay)
            elif self.selector.select(delay):
                self._poll()

    # --- lockstep --------------------------------------------------------------------------

    def _flush(self) -> None:
        for link in self.links:
            link.flush()

    def _timesync_request(self, ts_ns: int) -> None:
        msg = mavlink.MAVLink_timesync_message(0, ts_ns)
        for link in self.links:
            link.send(msg)
        self._flush()

    def _lockstep_handshake(self) -> None:
        """Announce frame 0 until the companion answers; nothing else is sent before that."""
        self._lockstep_until(0, first=True)

    def _lockstep_wait(self) -> None:
        self._lockstep_until(self.vehicle.clock.time_us * 1000)

    def _lockstep_until(self, ts_ns: int, first: bool = False) -> None:
        self.lockstep_reply_ns = None
        self._timesync_request(ts_ns)
        started = last_sent = time.monotonic()
        while self.lockstep_reply_ns != ts_ns and not self._should_stop():
            self.selector.select(LOCKSTEP_RESEND_S)
            self._poll()
            if self.lockstep_reply_ns == ts_ns:
                return
            now = time.monotonic()
            if first and now - last_sent >= LOCKSTEP_RESEND_S:
                self._timesync_request(ts_ns)
                last_sent = now
            patience = self.options.lockstep_patience_s
            if now - started > patience and not first:
                raise SitlError(f"lockstep: no TIMESYNC answer for {patience:.0f} s")

    # --- per frame ---------------------------------------------------------------------------

    def _poll(self) -> None:
        for i, link in enumerate(self.links):
            for msg in link.receive():
                for j in self.router.forward(msg, i, len(self.links)):
                    self.links[j].forward(bytes(msg.get_msgbuf()))
                handler = self.handlers.get(msg.get_type())
                if handler is None:
                    self.unhandled += 1
                    continue
                try:
                    handler(link, msg)
                except Exception:  # a malformed message must never stop the vehicle
                    log.exception("handling %s failed", msg.get_type())
                    link.stats.bad += 1
        self._flush_statustext()
        self.mission_protocol.poll()

    def _sense(self) -> None:
        v = self.vehicle
        s = v.state
        readings = self.arva.receiver.update(
            v.time_s, s.pos_ned_m, _rotation(s.quat), v.battery.current_a
        )
        if self.nav_log is not None and v.clock.tick % self._nav_log_ticks == 0:
            est, true = v.estimate.pos_ned_m, s.pos_ned_m
            self.nav_log.write(v.time_s, (est[0] - true[0], est[1] - true[1], est[2] - true[2]))
        for r in readings:
            msg = self.arva.message(r)
            for link in self.links:
                link.send(msg, ARVA_COMPONENT)

    def _send_due(self) -> None:
        tick = self.vehicle.clock.tick
        home = self.autopilot.home_ned_m
        home_changed = home != self._last_home_sent
        self._last_home_sent = home
        built: dict[int, mavlink.MAVLink_message | None] = {}
        for link in self.links:
            for msg_id, interval in link.intervals.items():
                due = link.next_due.get(msg_id, 0)
                if interval <= 0 or tick < due:
                    continue
                # Keep the phase: the mean rate is the one asked for even when it is not a
                # divisor of the frame rate (20 Hz: 60 and 40 ms apart), at most one a frame.
                due += interval
                link.next_due[msg_id] = due if due > tick else tick + interval
                if msg_id in built:
                    msg = built[msg_id]
                else:
                    msg = built[msg_id] = self.builders[msg_id]()
                if msg is None:
                    continue  # nothing to report (no rangefinder fitted)
                link.send(msg)
                if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                    link.send(self.arva.heartbeat(), ARVA_COMPONENT)
            if home_changed and self.autopilot.armed:
                link.send(self.telemetry.home_position())

    def _flush_statustext(self) -> None:
        for severity, text in self.autopilot.messages:
            self._broadcast(mavlink.MAVLink_statustext_message(int(severity), text.encode()))
        self.autopilot.messages.clear()
        auto = self.autopilot.auto
        if auto is not None and auto.events:
            for kind, seq in auto.events:
                if kind == "current":
                    self._broadcast(mavlink.MAVLink_mission_current_message(seq))
                else:
                    self._broadcast(mavlink.MAVLink_mission_item_reached_message(seq))
            auto.events.clear()

    def _broadcast(
        self, msg: mavlink.MAVLink_message, component: int = AUTOPILOT_COMPONENT
    ) -> None:
        for link in self.links:
            link.send(msg, component)

    # --- streams -------------------------------------------------------------------------------

    def _default_streams(self, link: Link) -> None:
        for msg_id, hz in DEFAULT_RATES_HZ.items():
            link.intervals[msg_id] = self._interval_ticks(hz)
        link.next_due = {msg_id: 0 for msg_id in link.intervals}

    def _interval_ticks(self, hz: float) -> int:
        """Mean ticks between sends (messages go out at I/O frames, at most one per frame)."""
        if hz <= 0:
            return 0
        return max(1, round(self.vehicle.clock.rate_hz / hz))

    def _set_interval(self, link: Link, msg_id: int, interval_us: float) -> Outcome:
        if msg_id not in self.builders or msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return Outcome(CommandResult.UNSUPPORTED, f"Message {msg_id} cannot be streamed")
        if interval_us == -1:
            link.intervals[msg_id] = 0
        elif interval_us == 0:
            link.intervals[msg_id] = self._interval_ticks(DEFAULT_RATES_HZ.get(msg_id, 0.0))
        elif interval_us > 0 and math.isfinite(interval_us):
            link.intervals[msg_id] = self._interval_ticks(1e6 / interval_us)
        else:
            return Outcome(CommandResult.DENIED, f"Interval {interval_us} rejected")
        link.next_due[msg_id] = self.vehicle.clock.tick
        return ACCEPTED

    def _on_request_data_stream(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        groups = STREAM_GROUPS.keys() if msg.req_stream_id == 0 else [msg.req_stream_id]
        hz = float(msg.req_message_rate) if msg.start_stop else 0.0
        for g in groups:
            for msg_id in STREAM_GROUPS.get(g, ()):
                link.intervals[msg_id] = self._interval_ticks(hz)
                link.next_due[msg_id] = self.vehicle.clock.tick

    # --- addressing ----------------------------------------------------------------------------

    def _addressed(
        self, handler: Callable[[Link, mavlink.MAVLink_message], None]
    ) -> Callable[[Link, mavlink.MAVLink_message], None]:
        def handle(link: Link, msg: mavlink.MAVLink_message) -> None:
            if self._for_me(msg.target_system, msg.target_component):
                handler(link, msg)

        return handle

    def _for_me(
        self, target_system: int, target_component: int, component: int = AUTOPILOT_COMPONENT
    ) -> bool:
        return target_system in (0, self.options.sysid) and target_component in (0, component)

    # --- handlers: heartbeat, time ----------------------------------------------------------

    def _on_heartbeat(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        self.autopilot.gcs_heartbeat(msg.get_srcSystem(), self.vehicle.time_s)

    def _on_timesync(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        if msg.tc1 == 0:
            link.send(mavlink.MAVLink_timesync_message(self.vehicle.clock.time_us * 1000, msg.ts1))
        else:
            self.lockstep_reply_ns = msg.ts1

    def _on_ftp(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        """MAVFTP: NAK everything, so that ground stations fall back to the parameter protocol."""
        payload = bytes(msg.payload)
        seq = int.from_bytes(payload[0:2], "little")
        session, opcode = payload[2], payload[3]
        nak = bytearray(251)
        nak[0:2] = ((seq + 1) % 65536).to_bytes(2, "little")
        nak[2] = session
        nak[3] = 129  # NAK
        nak[4] = 1  # size: one error byte
        nak[5] = opcode
        nak[12] = 10 if opcode in (4, 6) else 7  # FileNotFound for opens, else UnknownCommand
        link.send(
            mavlink.MAVLink_file_transfer_protocol_message(
                0, msg.get_srcSystem(), msg.get_srcComponent(), list(nak)
            )
        )

    # --- handlers: commands ------------------------------------------------------------------

    def _ack(
        self,
        link: Link,
        msg: mavlink.MAVLink_message,
        command: int,
        outcome: Outcome,
        component: int,
    ) -> None:
        link.send(
            mavlink.MAVLink_command_ack_message(
                command, int(outcome.result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
            component,
        )
        if outcome.text and outcome.result is not CommandResult.ACCEPTED:
            # The autopilot has queued its own refusals; the peripheral's are sent here.
            if component != AUTOPILOT_COMPONENT:
                link.send(
                    mavlink.MAVLink_statustext_message(
                        int(Severity.WARNING), outcome.text.encode()[:50]
                    ),
                    component,
                )
            elif outcome.result is CommandResult.UNSUPPORTED:
                link.send(
                    mavlink.MAVLink_statustext_message(
                        int(Severity.DEBUG), outcome.text.encode()[:50]
                    )
                )
        self._flush_statustext()

    def _on_command_long(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(link, msg, msg.command, params, None)

    def _on_command_int(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(link, msg, msg.command, params, msg.frame)

    def _command(
        self,
        link: Link,
        msg: mavlink.MAVLink_message,
        command: int,
        params: tuple[float, ...],
        int_frame: int | None,
    ) -> None:
        if (
            self._for_me(msg.target_system, msg.target_component, ARVA_COMPONENT)
            and msg.target_component == ARVA_COMPONENT
        ):
            self._ack(link, msg, command, self.arva.command(command, params), ARVA_COMPONENT)
            return
        if not self._for_me(msg.target_system, msg.target_component):
            return
        try:
            outcome = self._autopilot_command(link, command, params, int_frame)
        except Exception:
            log.exception("command %s failed", command)
            outcome = Outcome(CommandResult.FAILED, f"Command {command} failed")
        self._ack(link, msg, command, outcome, AUTOPILOT_COMPONENT)

    def _autopilot_command(
        self, link: Link, command: int, p: tuple[float, ...], int_frame: int | None
    ) -> Outcome:
        ap = self.autopilot
        now = self.vehicle.time_s
        if command == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return ap.refuse("Mode change failed: custom mode flag not set")
            return ap.set_mode(_int_param(p[1]), now)
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return ap.arm(now, force=p[1] == FORCE_ARM_MAGIC)
            if p[0] == 0.0:
                return ap.disarm(now, force=p[1] == FORCE_DISARM_MAGIC)
            return ap.refuse(f"Arm: param1 {p[0]} is neither 0 nor 1")
        if command == mavlink.MAV_CMD_NAV_TAKEOFF:
            return ap.takeoff(p[6], now)
        if command == mavlink.MAV_CMD_NAV_LAND:
            return ap.set_mode(Mode.LAND, now)
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.set_mode(Mode.RTL, now)
        if command == mavlink.MAV_CMD_CONDITION_YAW:
            return ap.condition_yaw(p[0], p[1], p[2], p[3] != 0.0)
        if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return ap.change_speed(p[0], p[1])
        if command == mavlink.MAV_CMD_DO_FENCE_ENABLE:
            if p[0] not in (0.0, 1.0):
                return ap.refuse(f"Fence: param1 {p[0]} is neither 0 nor 1")
            self.params.set("FENCE_ENABLE", p[0])
            return ACCEPTED
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(link, _int_param(p[0]), p[1])
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(link, _int_param(p[0]))
        if command == mavlink.MAV_CMD_GET_HOME_POSITION:
            return self._request_message(link, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request_message(link, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        if command == mavlink.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, int_frame)
        return Outcome(CommandResult.UNSUPPORTED, f"Command {command} unsupported")

    def _request_message(self, link: Link, msg_id: int) -> Outcome:
        if msg_id == mavlink.MAVLINK_MSG_ID_PARAM_VALUE:
            return Outcome(CommandResult.DENIED, "Use PARAM_REQUEST_READ for parameters")
        builder = self.builders.get(msg_id)
        if builder is None:
            return Outcome(CommandResult.UNSUPPORTED, f"Message {msg_id} not available")
        link.send(builder())
        return ACCEPTED

    def _reposition(self, p: tuple[float, ...], int_frame: int | None) -> Outcome:
        """MAV_CMD_DO_REPOSITION (COMMAND_INT): fly to a lat/lon/alt in GUIDED."""
        ap = self.autopilot
        if ap.mode is not Mode.GUIDED or int_frame is None:
            return ap.refuse("Reposition: only as COMMAND_INT in GUIDED")
        try:
            pos = self._global_to_ned(int(p[4]), int(p[5]), p[6], int_frame)
            target = guided.decode_global(
                type_mask=3576,
                frame=int_frame,
                pos=pos,
                vel=(0.0, 0.0, 0.0),
                acc=(0.0, 0.0, 0.0),
                yaw=0.0,
                yaw_rate=0.0,
                current_pos_ned_m=self.vehicle.estimate.pos_ned_m,
                current_yaw_rad=self.vehicle.estimate.yaw_rad,
            )
        except guided.SetpointError as exc:
            return ap.refuse(str(exc))
        ap.set_guided_target(target, self.vehicle.time_s)
        return ACCEPTED

    def _on_set_mode(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system in (0, self.options.sysid):
            self.autopilot.set_mode(msg.custom_mode, self.vehicle.time_s)

    # --- handlers: setpoints -----------------------------------------------------------------

    def _on_set_position_target(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        """SET_POSITION_TARGET_LOCAL_NED or _GLOBAL_INT; ignored outside GUIDED, as ArduCopter."""
        if self.autopilot.mode is not Mode.GUIDED:
            return
        est = self.vehicle.estimate
        try:
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                decode, pos = guided.decode_local, (msg.x, msg.y, msg.z)
            else:
                decode, pos = guided.decode_global, (0.0, 0.0, 0.0)
                if not msg.type_mask & guided.POS_IGNORE:
                    pos = self._global_to_ned(
                        msg.lat_int, msg.lon_int, msg.alt, msg.coordinate_frame
                    )
            target = decode(
                type_mask=msg.type_mask,
                frame=msg.coordinate_frame,
                pos=pos,
                vel=(msg.vx, msg.vy, msg.vz),
                acc=(msg.afx, msg.afy, msg.afz),
                yaw=msg.yaw,
                yaw_rate=msg.yaw_rate,
                current_pos_ned_m=est.pos_ned_m,
                current_yaw_rad=est.yaw_rad,
            )
        except guided.SetpointError as exc:
            # ArduCopter stops (mode_guided.init) rather than fly on along the last target.
            self._reject_setpoint(str(exc))
            target = guided.stop(msg.type_mask, msg.coordinate_frame)
        self.autopilot.set_guided_target(target, self.vehicle.time_s)

    def _global_to_ned(
        self, lat_e7: int, lon_e7: int, alt_m: float, frame: int
    ) -> tuple[float, float, float]:
        if not (
            -900_000_000 <= lat_e7 <= 900_000_000 and -1_800_000_000 <= lon_e7 <= 1_800_000_000
        ):
            raise guided.SetpointError("Guided: latitude/longitude out of range")
        if not math.isfinite(alt_m) or abs(alt_m) > 100_000:
            raise guided.SetpointError(f"Guided: altitude {alt_m!r} rejected")
        if frame not in guided.GLOBAL_FRAMES:
            raise guided.SetpointError(f"Guided: frame {frame} not supported")
        home = self.world.home
        point = Geodetic(lat_e7 * 1e-7, lon_e7 * 1e-7, home.alt_m)
        n, e, _ = ned_from_geodetic(home, point)
        if frame in (guided.Frame.GLOBAL, guided.Frame.GLOBAL_INT):
            d = home.alt_m - alt_m
        elif frame in (guided.Frame.GLOBAL_RELATIVE_ALT, guided.Frame.GLOBAL_RELATIVE_ALT_INT):
            d = self.autopilot.home_ned_m[2] - alt_m
        else:
            d = self.vehicle.ground_down_m(n, e) - alt_m
        return n, e, d

    def _reject_setpoint(self, text: str) -> None:
        # Rejections of a 25 Hz stream would flood the link: one STATUSTEXT a second, whatever
        # the reason (keyed on the text, which holds the value, a stream of distinct bad values
        # sent one each and grew the table without bound).
        now = self.vehicle.time_s
        if now - self._rejected_at >= 1.0:
            self._rejected_at = now
            self.autopilot.say(Severity.WARNING, text)


def _int_param(value: float) -> int:
    if not math.isfinite(value) or abs(value) > 2**31:
        return -1
    return int(value)


def _rotation(q: tuple[float, float, float, float]) -> Sequence[Sequence[float]]:
    """Rotation matrix body→NED of a unit quaternion (rows)."""
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


__all__ = ["SimOptions", "Simulation"]
