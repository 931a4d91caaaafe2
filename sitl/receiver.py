"""``python -m sitl.receiver``: the ARVA receiver as a MAVLink node attached to any vehicle.

    python -m sitl.receiver --vehicle ENDPOINT [--world W.yaml] [--seed N] [--truth-out T.json]
                            [--target-system N] [-v]

The bundled SITL carries its receiver on board (:mod:`sitl.peripheral`). This is the same
receiver as a program of its own, for a vehicle that has none — ArduPilot's ArduCopter SITL
(``--serial1 udpclient:127.0.0.1:14541`` here, ``--vehicle udpin:127.0.0.1:14541`` for the
node), another simulator, a vehicle in the loop: the model of :mod:`sitl.arva`, the MAVLink face
of :class:`sitl.peripheral.ArvaPeripheral`, the world's transmitters placed from ``--seed``
exactly as ``python -m sitl --seed N`` places them (the same truth file, the same receiver unit).

On the link it:

- attaches to the first autopilot it hears (component 1; ``--target-system`` to choose one) and
  is component 158 (MAV_COMP_ID_PERIPHERAL) of that system, as on the bundled SITL;
- asks for the streams it needs with SET_MESSAGE_INTERVAL (which sets the rates of its own link
  only): SIM_STATE, ATTITUDE and GLOBAL_POSITION_INT at 50 Hz, SYS_STATUS (the motors' current,
  which raises the noise floor) and HOME_POSITION;
- takes the pose from SIM_STATE where a simulator sends it — the simulated vehicle's true state,
  since the receiver is a physical sensor on the airframe, not a reader of the EKF — and from
  GLOBAL_POSITION_INT + ATTITUDE (the vehicle's own estimate) where none comes; positions are
  local NED metres about the world's home, in ArduPilot's flat-earth convention;
- runs the model on the vehicle's clock: ``time_boot_ms`` of the autopilot's messages (SIM_STATE
  has no time field: it takes the time of the ATTITUDE sent in the same pass). The wall clock
  only paces its own request retries, never the model;
- checks, before it publishes anything, that the vehicle's home (HOME_POSITION, or the first
  SIM_STATE of a vehicle still disarmed) is the world's home, and refuses with one line if not;
- publishes every reading as DEBUG_FLOAT_ARRAY "ARVA" stamped on the vehicle's clock, a HEARTBEAT
  each second of vehicle time, and answers MAV_CMD_USER_1 (mark / unmark) with COMMAND_ACK (and a
  STATUSTEXT saying why on a refusal).

``--truth-out`` writes the run's ground truth (the shape of the bundled SITL's ``truth.json``, for
``companion fly --truth``) before it starts and, when the pose is the simulator's true one,
``nav_error.csv`` beside it: the vehicle's estimated minus its true position each second, as the
bundled SITL logs it (:mod:`sitl.navlog`).
"""

from __future__ import annotations

import argparse
import logging
import math
import pathlib
import select
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NoReturn

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import AvalancheError, ConfigError, Geodetic, cliargs, ned_from_geodetic
from avalanche.version import version_text
from sitl.arva import ArvaReceiver
from sitl.autopilot.control import quat_from_euler
from sitl.autopilot.modes import CommandResult, Outcome, Severity
from sitl.mavlink_io import Link, TcpClientEndpoint, open_endpoint, parse_endpoint
from sitl.navlog import FILE_NAME as NAV_LOG_NAME
from sitl.navlog import NavErrorLog
from sitl.peripheral import COMPONENT_ID, ArvaPeripheral
from sitl.sim import _rotation as rotation_body_to_ned
from sitl.world import World, WorldConfig, build_world, load_world_config, write_truth

log = logging.getLogger("sitl.receiver")

EXIT_USAGE = 2
EXIT_LINK = 1
AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1
POSE_RATE_HZ = 50.0
"""The bundled SITL's receiver measures once per 50 Hz I/O frame: so does this one."""
STREAMS_HZ: tuple[tuple[int, float], ...] = (
    (mavlink.MAVLINK_MSG_ID_SIM_STATE, POSE_RATE_HZ),
    (mavlink.MAVLINK_MSG_ID_ATTITUDE, POSE_RATE_HZ),
    (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, POSE_RATE_HZ),
    (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2.0),
    (mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5),
)
REQUEST_RETRY_S = 1.0
"""Wall seconds between two requests for a stream that has not come (link logic, not model)."""
REQUEST_ATTEMPTS = 5
SILENT_STREAMS_S = 3.0
"""Wall seconds without a pose while the autopilot is heard: ask for the streams again (the
vehicle rebooted, or forgot this link's rates)."""
HOME_TOLERANCE_M = 10.0
"""The vehicle's home may lie this far (horizontally, and vertically) from the world's."""
TRUE_POSE_GRACE_S = 2.0
"""Vehicle seconds to wait for a SIM_STATE before taking the vehicle's estimate instead."""
TRUE_POSE_STALE_S = 1.0
"""A SIM_STATE older than this (vehicle seconds) no longer counts as the current pose."""
REBOOT_BACKSTEP_S = 2.0
"""The vehicle's clock going back further than this is a reboot: the receiver starts afresh."""
HEARTBEAT_PERIOD_S = 1.0
NAV_LOG_PERIOD_S = 1.0
GPI_EXTRAPOLATE_S = 0.2
"""At most this far (vehicle seconds) is a GLOBAL_POSITION_INT carried on with its velocity."""


class ReceiverError(AvalancheError):
    """The node cannot go on (the vehicle's home is not the world's, the link closed)."""


# --------------------------------------------------------------------------------------------
# The world and the receiver of a seed, as ``python -m sitl --seed N`` draws them.


def world_of_seed(config: WorldConfig, seed: int) -> World:
    """The run's world for ``seed``: the draws of ``sitl/__main__.py`` (the same truth)."""
    return build_world(config, np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0]))


def receiver_of_seed(world: World, seed: int) -> ArvaReceiver:
    """The receiver unit of ``seed``: the generator :class:`sitl.sim.Simulation` gives its
    onboard receiver (same unit errors, same draw order)."""
    _, arva_rng = np.random.default_rng(seed).spawn(2)
    return ArvaReceiver(world.transmitters, world.arva, arva_rng)


# --------------------------------------------------------------------------------------------
# Poses from the vehicle's messages.


Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class Pose:
    """Where the antennas are, on the vehicle's clock."""

    time_s: float
    pos_ned_m: Vec3
    """NED metres about the world's home."""
    quat: Quat
    """Body (FRD) → NED."""
    true: bool
    """The simulator's own state (SIM_STATE), not the vehicle's estimate."""


def _sim_state_geodetic(msg: mavlink.MAVLink_message) -> Geodetic | None:
    """SIM_STATE's position: ``lat_int``/``lon_int`` (degE7) where sent, else the floats (which
    ArduPilot 4.6 fills in degE7 too, earlier versions in degrees)."""
    lat_int, lon_int = getattr(msg, "lat_int", 0), getattr(msg, "lon_int", 0)
    if lat_int or lon_int:
        lat, lon = lat_int * 1e-7, lon_int * 1e-7
    else:
        lat, lon = float(msg.lat), float(msg.lon)
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            lat, lon = lat * 1e-7, lon * 1e-7
    if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(msg.alt)):
        return None
    if lat == 0.0 and lon == 0.0:
        return None
    return Geodetic(lat, lon, float(msg.alt))


def _unit_quat(q: Sequence[float]) -> Quat | None:
    n = math.sqrt(sum(c * c for c in q))
    if not math.isfinite(n) or n < 1e-6:
        return None
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@dataclass
class PoseTracker:
    """The vehicle's clock and pose from its autopilot's messages (pure: no I/O, no wall clock).

    :meth:`feed` returns the pose a message gives, or None. SIM_STATE poses are taken at the
    clock's time; estimated ones (GLOBAL_POSITION_INT + ATTITUDE) only while no SIM_STATE has
    come for ``TRUE_POSE_STALE_S``, and once ``TRUE_POSE_GRACE_S`` have passed without any.
    """

    home: Geodetic
    clock_s: float | None = None
    """The vehicle's time: the latest ``time_boot_ms`` of its autopilot, seconds."""
    first_clock_s: float | None = None
    armed: bool = False
    current_a: float = 0.0
    vehicle_home: Geodetic | None = None
    true_pose_s: float | None = None
    """When the last SIM_STATE came (vehicle time)."""
    rebooted: bool = False
    """Set when the clock went back (a reboot); the owner clears it."""
    _gpi: tuple[float, Vec3, Vec3] | None = None
    """Latest GLOBAL_POSITION_INT: time, NED position, NED velocity."""
    _attitude: tuple[float, Quat] | None = None
    last_true_point: Geodetic | None = None
    """The latest SIM_STATE position."""

    def estimated_pos_at(self, t: float) -> Vec3 | None:
        """The vehicle's own position estimate at ``t`` (carried on with its velocity)."""
        if self._gpi is None:
            return None
        tg, (n, e, d), (vn, ve, vd) = self._gpi
        dt = t - tg
        if abs(dt) > GPI_EXTRAPOLATE_S:
            return None
        return n + vn * dt, e + ve * dt, d + vd * dt

    def _tick_clock(self, time_boot_ms: int) -> None:
        t = time_boot_ms / 1000.0
        if self.clock_s is not None and t < self.clock_s - REBOOT_BACKSTEP_S:
            self.rebooted = True
            self.clock_s = None
            self.true_pose_s = None
            self._gpi = None
            self._attitude = None
        if self.clock_s is None:
            self.clock_s = t
            if self.first_clock_s is None or self.rebooted:
                self.first_clock_s = t
        else:
            self.clock_s = max(self.clock_s, t)

    def _estimate_allowed(self) -> bool:
        now = self.clock_s
        if now is None:
            return False
        if self.true_pose_s is not None:
            return now - self.true_pose_s > TRUE_POSE_STALE_S
        start = self.first_clock_s if self.first_clock_s is not None else now
        return now - start >= TRUE_POSE_GRACE_S

    def feed(self, msg: mavlink.MAVLink_message) -> Pose | None:
        mtype = msg.get_type()
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None:
            self._tick_clock(int(tb))
        if mtype == "HEARTBEAT":
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif mtype == "SYS_STATUS":
            # current_battery: 10 mA units, −1 when not measured.
            self.current_a = max(0.0, msg.current_battery / 100.0)
        elif mtype == "HOME_POSITION":
            self.vehicle_home = Geodetic(
                msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3
            )
        elif mtype == "SIM_STATE":
            return self._true_pose(msg)
        elif mtype == "GLOBAL_POSITION_INT":
            if msg.lat == 0 and msg.lon == 0:
                return None  # no position yet (ArduPilot before its EKF has an origin)
            point = Geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
            vel = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
            self._gpi = (msg.time_boot_ms / 1000.0, ned_from_geodetic(self.home, point), vel)
            return self._estimated_pose(msg.time_boot_ms / 1000.0)
        elif mtype == "ATTITUDE" and all(math.isfinite(v) for v in (msg.roll, msg.pitch, msg.yaw)):
            q = quat_from_euler(msg.roll, msg.pitch, msg.yaw)
            self._attitude = (msg.time_boot_ms / 1000.0, q)
            return self._estimated_pose(msg.time_boot_ms / 1000.0)
        return None

    def _true_pose(self, msg: mavlink.MAVLink_message) -> Pose | None:
        if self.clock_s is None:
            return None  # no time to put it at yet
        point = _sim_state_geodetic(msg)
        q = _unit_quat((msg.q1, msg.q2, msg.q3, msg.q4))
        if point is None or q is None:
            return None
        self.true_pose_s = self.clock_s
        self.last_true_point = point
        return Pose(self.clock_s, ned_from_geodetic(self.home, point), q, true=True)

    def _estimated_pose(self, t: float) -> Pose | None:
        if self._attitude is None or not self._estimate_allowed():
            return None
        pos = self.estimated_pos_at(t)
        if pos is None:
            return None
        return Pose(t, pos, self._attitude[1], true=False)


# --------------------------------------------------------------------------------------------
# The node: one link to the vehicle.


@dataclass
class _Request:
    msg_id: int
    hz: float
    attempts: int = 0
    sent_wall_s: float = -math.inf
    answered: bool = False
    """The message has arrived (or the vehicle refused the rate)."""


class ReceiverNode:
    """The receiver on one MAVLink link to a vehicle.

    Args:
        world: the run's world (transmitters, home, receiver settings).
        seed: the run's seed (the receiver unit's errors and its noise).
        link: the open link to the vehicle; its system id is set once the vehicle is heard.
        target_system: attach only to this system (None: the first autopilot heard).
        nav_log: where to log the vehicle's navigation error, when its true pose is known.
        say: where one-line notices go (stdout by default).
    """

    def __init__(
        self,
        world: World,
        seed: int,
        link: Link,
        *,
        target_system: int | None = None,
        nav_log: pathlib.Path | None = None,
        say: Callable[[str], None] = print,
    ) -> None:
        self.world = world
        self.seed = seed
        self.link = link
        self.target_system = target_system
        self.sysid: int | None = None
        self.say = say
        self.tracker = PoseTracker(world.home)
        self.peripheral = ArvaPeripheral(receiver_of_seed(world, seed))
        self.requests = [_Request(m, hz) for m, hz in STREAMS_HZ]
        self.home_checked = False
        self._home_position_checked = False
        self.published = 0
        self.marks = 0
        self.source: str | None = None
        """Which pose the model runs on: "SIM_STATE" or "estimate"."""
        self._next_heartbeat_s = -math.inf
        self._next_nav_s = -math.inf
        self._last_pose_wall_s = -math.inf
        self._last_time_s = -math.inf
        self._nav_log_path = nav_log
        self.nav_log: NavErrorLog | None = None

    # -- incoming -------------------------------------------------------------------------------

    def handle(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        """One message from the link."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.sysid is None:
            if self._is_autopilot_heartbeat(msg):
                self._attach(src[0], wall_s)
            else:
                return
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg)
            return
        if src != (self.sysid, AUTOPILOT):
            return
        if mtype == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        for r in self.requests:
            if r.msg_id == msg.get_msgId():
                r.answered = True
        pose = self.tracker.feed(msg)
        if self.tracker.rebooted:
            self._restart()
        home = self.tracker.vehicle_home
        if mtype == "HOME_POSITION" and home is not None and not self._home_position_checked:
            # The first one only: a vehicle re-homes where it arms, and a receiver must never
            # quit in flight.
            self._home_position_checked = True
            self._check_home("home (HOME_POSITION)", home)
        if pose is None:
            return
        self._last_pose_wall_s = wall_s
        fix = self.tracker.last_true_point
        if pose.true and fix is not None and not self.home_checked and not self.tracker.armed:
            self._check_home("position (SIM_STATE, disarmed)", fix)
        if not self.home_checked:
            return
        self._measure(pose)

    def _is_autopilot_heartbeat(self, msg: mavlink.MAVLink_message) -> bool:
        return (
            msg.get_type() == "HEARTBEAT"
            and msg.get_srcComponent() == AUTOPILOT
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and msg.type != mavlink.MAV_TYPE_GCS
            and (self.target_system is None or msg.get_srcSystem() == self.target_system)
        )

    def _attach(self, sysid: int, wall_s: float) -> None:
        self.sysid = sysid
        self.link.system_id = sysid
        self.say(f"sitl.receiver: vehicle {sysid} heard; receiver is its component {COMPONENT_ID}")
        self._request_streams(wall_s)

    def _restart(self) -> None:
        """The vehicle rebooted: a receiver switched on afresh (marks forgotten), streams asked
        for again."""
        self.tracker.rebooted = False
        self.peripheral = ArvaPeripheral(receiver_of_seed(self.world, self.seed))
        self._last_time_s = -math.inf
        self._next_heartbeat_s = -math.inf
        self._next_nav_s = -math.inf
        for r in self.requests:
            r.attempts, r.answered, r.sent_wall_s = 0, False, -math.inf
        self.say("sitl.receiver: the vehicle's clock went back (a reboot?): receiver restarted")

    def _check_home(self, what: str, point: Geodetic) -> None:
        home = self.world.home
        n, e, d = ned_from_geodetic(home, point)
        horizontal = math.hypot(n, e)
        if horizontal > HOME_TOLERANCE_M or abs(d) > HOME_TOLERANCE_M:
            raise ReceiverError(
                f"the vehicle's {what} {point.lat_deg:.7f}, {point.lon_deg:.7f}, "
                f"{point.alt_m:.1f} m is {horizontal:.0f} m ({-d:+.0f} m up) from the world's "
                f"home {home.lat_deg:.7f}, {home.lon_deg:.7f}, {home.alt_m:.1f} m: start the "
                f"vehicle there (ArduPilot: --home {home.lat_deg},{home.lon_deg},"
                f"{home.alt_m:g},0) or give the world of its home"
            )
        if not self.home_checked:
            self.home_checked = True
            self.say(
                f"sitl.receiver: the vehicle's {what} is {horizontal:.1f} m from the world's "
                "home: publishing"
            )

    def _measure(self, pose: Pose) -> None:
        if pose.time_s < self._last_time_s:
            return  # out of order (an estimate behind a SIM_STATE): the model never goes back
        source = "SIM_STATE" if pose.true else "estimate"
        if source != self.source:
            self.source = source
            self.say(
                "sitl.receiver: pose from "
                + (
                    "SIM_STATE (the simulator's true state)"
                    if pose.true
                    else "GLOBAL_POSITION_INT + ATTITUDE (the vehicle's estimate: no SIM_STATE)"
                )
            )
        self._last_time_s = pose.time_s
        readings = self.peripheral.receiver.update(
            pose.time_s, pose.pos_ned_m, rotation_body_to_ned(pose.quat), self.tracker.current_a
        )
        for r in readings:
            self.link.send(self.peripheral.message(r), COMPONENT_ID)
            self.published += 1
        if pose.true:
            self._log_nav(pose)

    def _log_nav(self, pose: Pose) -> None:
        if self._nav_log_path is None or pose.time_s < self._next_nav_s:
            return
        est = self.tracker.estimated_pos_at(pose.time_s)
        if est is None:
            return
        if self.nav_log is None:
            self.nav_log = NavErrorLog(self._nav_log_path)
        self._next_nav_s = math.floor(pose.time_s / NAV_LOG_PERIOD_S + 1.0) * NAV_LOG_PERIOD_S
        t = pose.pos_ned_m
        self.nav_log.write(pose.time_s, (est[0] - t[0], est[1] - t[1], est[2] - t[2]))

    # -- commands -------------------------------------------------------------------------------

    def _command(self, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system != self.sysid or msg.target_component != COMPONENT_ID:
            return
        if msg.get_type() == "COMMAND_LONG":
            p5, p6, p7 = msg.param5, msg.param6, msg.param7
        else:
            p5, p6, p7 = float(msg.x), float(msg.y), msg.z
        params = (msg.param1, msg.param2, msg.param3, msg.param4, p5, p6, p7)
        outcome = self.peripheral.command(msg.command, params)
        if outcome.result is CommandResult.ACCEPTED and msg.command == mavlink.MAV_CMD_USER_1:
            self.marks += 1
        self._ack(msg, outcome)

    def _ack(self, msg: mavlink.MAVLink_message, outcome: Outcome) -> None:
        self.link.send(
            mavlink.MAVLink_command_ack_message(
                msg.command, int(outcome.result), 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            ),
            COMPONENT_ID,
        )
        if outcome.result is not CommandResult.ACCEPTED and outcome.text:
            self.link.send(
                mavlink.MAVLink_statustext_message(
                    int(Severity.WARNING), outcome.text.encode()[:50]
                ),
                COMPONENT_ID,
            )

    # -- outgoing -------------------------------------------------------------------------------

    def _request_streams(self, wall_s: float) -> None:
        for r in self.requests:
            if r.answered or r.attempts >= REQUEST_ATTEMPTS:
                continue
            if wall_s - r.sent_wall_s < REQUEST_RETRY_S:
                continue
            r.attempts += 1
            r.sent_wall_s = wall_s
            assert self.sysid is not None
            self.link.send(
                mavlink.MAVLink_command_long_message(
                    self.sysid,
                    AUTOPILOT,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    r.msg_id,
                    1e6 / r.hz,
                    0,
                    0,
                    0,
                    0,
                    0,
                ),
                COMPONENT_ID,
            )

    def housekeeping(self, wall_s: float) -> None:
        """Retries and the heartbeat: once per loop."""
        if self.sysid is None:
            return
        if wall_s - self._last_pose_wall_s > SILENT_STREAMS_S and all(
            r.attempts >= REQUEST_ATTEMPTS or r.answered for r in self.requests
        ):
            # Heard, but no pose for a while: the vehicle forgot this link's rates.
            for r in self.requests:
                r.attempts, r.answered = 0, False
            self._last_pose_wall_s = wall_s
        self._request_streams(wall_s)
        now = self.tracker.clock_s
        if self.home_checked and now is not None and now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + HEARTBEAT_PERIOD_S
            self.link.send(self.peripheral.heartbeat(), COMPONENT_ID)

    def close(self) -> None:
        if self.nav_log is not None:
            self.nav_log.close()
        self.link.close()


# --------------------------------------------------------------------------------------------
# The program.


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"sitl.receiver: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m sitl.receiver",
        description="The ARVA receiver as a MAVLink node (component 158) attached to a vehicle.",
    )
    p.add_argument(
        "--vehicle",
        required=True,
        metavar="ENDPOINT",
        help="the vehicle's MAVLink, e.g. udpin:127.0.0.1:14541 (ArduCopter --serial1 "
        "udpclient:127.0.0.1:14541) or tcp:127.0.0.1:5762",
    )
    p.add_argument("--world", type=pathlib.Path, help="world file (default configs/world.yaml)")
    p.add_argument(
        "--seed",
        type=cliargs.seed,
        default=1,
        help="seed of the transmitters and the receiver, as python -m sitl's (default 1)",
    )
    p.add_argument(
        "--truth-out",
        type=pathlib.Path,
        metavar="FILE",
        help="write the ground truth here (for companion fly --truth), nav_error.csv beside it",
    )
    p.add_argument(
        "--target-system",
        type=cliargs.mavlink_id,
        metavar="N",
        help="attach only to this system id (default: the first autopilot heard)",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log what the node does")
    p.add_argument("--version", action="version", version=version_text("avalanche-sitl"))
    return p


def _open_link(text: str) -> Link:
    spec = parse_endpoint(text, "--vehicle")
    try:
        endpoint = open_endpoint(spec)
    except ConfigError as exc:
        raise ConfigError("--vehicle", exc.reason) from None
    # The system id is the vehicle's, learnt from its heartbeat before anything is sent.
    return Link(endpoint, system_id=0)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s: %(message)s",
    )
    try:
        world = world_of_seed(load_world_config(args.world), args.seed)
        link = _open_link(args.vehicle)
    except AvalancheError as exc:
        print(f"sitl.receiver: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    nav_path = None
    try:
        if args.truth_out is not None:
            write_truth(world, args.truth_out)
            nav_path = args.truth_out.parent / NAV_LOG_NAME
    except OSError as exc:
        link.close()
        print(
            f"sitl.receiver: error: --truth-out: {args.truth_out}: {exc.strerror or exc}",
            file=sys.stderr,
        )
        return EXIT_USAGE

    stop = False

    def _stop(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    node = ReceiverNode(
        world,
        args.seed,
        link,
        target_system=args.target_system,
        nav_log=nav_path,
        say=lambda text: print(text, flush=True),
    )
    print(
        f"sitl.receiver: {len(world.transmitters)} transmitters (seed {args.seed}), waiting "
        f"for a vehicle on {args.vehicle}"
        + (f"; truth in {args.truth_out}" if args.truth_out is not None else ""),
        flush=True,
    )
    code = 0
    try:
        run(node, lambda: stop)
    except ReceiverError as exc:
        print(f"sitl.receiver: error: {exc}", file=sys.stderr)
        code = EXIT_USAGE
    finally:
        node.close()
    t = node.tracker.clock_s
    print(
        f"sitl.receiver: stopped at {t if t is not None else 0.0:.1f} s vehicle time: "
        f"{node.published} readings published (pose from {node.source or 'nothing yet'}), "
        f"{node.marks} mark commands accepted",
        flush=True,
    )
    return code


def run(node: ReceiverNode, should_stop: Callable[[], bool]) -> None:
    """Serve the link until ``should_stop()`` (or a ReceiverError)."""
    link = node.link
    while not should_stop():
        sockets = link.endpoint.sockets()
        if isinstance(link.endpoint, TcpClientEndpoint) and not sockets:
            raise ReceiverError(f"the vehicle closed the connection ({link.endpoint.spec})")
        try:
            select.select(sockets, [], [], 0.1)
        except InterruptedError:
            continue
        wall = time.monotonic()
        for msg in link.receive():
            node.handle(msg, wall)
        node.housekeeping(wall)
        link.flush()


if __name__ == "__main__":
    sys.exit(main())
