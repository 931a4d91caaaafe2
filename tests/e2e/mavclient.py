"""A small pymavlink ground station for the end-to-end tests, and SITL process management.

Every wait is for a message or a state, bounded by a wall-clock timeout so that a broken
build fails instead of hanging; the simulation's own clock comes from the messages.
"""

import math
import os
import pathlib
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion import child
from companion.peer import bind_exclusively

REPO = pathlib.Path(__file__).resolve().parents[2]


@dataclass
class GroundStation:
    """A pymavlink connection listening where the SITL sends, with the latest of each message."""

    conn: mavutil.mavfile
    latest: dict[str, mavlink.MAVLink_message] = field(default_factory=dict)
    statustexts: list[str] = field(default_factory=list)
    severities: list[int] = field(default_factory=list)
    """MAV_SEVERITY of each of ``statustexts``."""
    time_boot_ms: int = 0

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    def _note(self, msg: mavlink.MAVLink_message) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT" and msg.get_srcComponent() != 1:
            t = f"HEARTBEAT/{msg.get_srcComponent()}"
        self.latest[t] = msg
        if t == "STATUSTEXT":
            self.statustexts.append(msg.text)
            self.severities.append(int(msg.severity))
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None and msg.get_srcComponent() == 1:
            self.time_boot_ms = max(self.time_boot_ms, tb)

    @property
    def sim_s(self) -> float:
        return self.time_boot_ms / 1000.0

    def pump(self, timeout_s: float = 0.05) -> mavlink.MAVLink_message | None:
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if msg is not None:
            self._note(msg)
        return msg

    def wait(
        self,
        predicate: Callable[[mavlink.MAVLink_message], bool],
        timeout_s: float = 30.0,
        what: str = "a message",
    ) -> mavlink.MAVLink_message:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.pump(0.2)
            if msg is not None and predicate(msg):
                return msg
        raise TimeoutError(f"no {what} within {timeout_s} s wall")

    def wait_type(
        self,
        mtype: str,
        cond: Callable[[mavlink.MAVLink_message], bool] = lambda m: True,
        timeout_s: float = 30.0,
    ) -> mavlink.MAVLink_message:
        return self.wait(lambda m: m.get_type() == mtype and cond(m), timeout_s, mtype)

    def command(
        self, command: int, *params: float, component: int = 1, timeout_s: float = 10.0
    ) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, component, command, 0, *p)
        ack = self.wait_type("COMMAND_ACK", lambda m: m.command == command, timeout_s)
        return int(ack.result)

    def set_mode(self, mode: int) -> int:
        return self.command(
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode
        )

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def set_interval(self, msg_id: int, hz: float) -> int:
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def local_position(self) -> mavlink.MAVLink_message:
        return self.wait_type("LOCAL_POSITION_NED")

    def until(
        self,
        cond: Callable[["GroundStation"], bool],
        sim_timeout_s: float,
        on_message: Callable[["GroundStation", mavlink.MAVLink_message], None] | None = None,
        wall_timeout_s: float = 120.0,
    ) -> float:
        """Pump messages until ``cond`` holds; returns the sim time it took (raises on timeout)."""
        start = self.sim_s
        deadline = time.monotonic() + wall_timeout_s
        while time.monotonic() < deadline:
            msg = self.pump(0.2)
            if msg is not None and on_message is not None:
                on_message(self, msg)
            if cond(self):
                return self.sim_s - start
            if self.sim_s - start > sim_timeout_s:
                raise TimeoutError(f"condition not met within {sim_timeout_s} sim s")
        raise TimeoutError(f"condition not met within {wall_timeout_s} s wall")

    # --- conveniences built on the above ------------------------------------------------

    def vehicle_heartbeat(self, timeout_s: float = 30.0) -> mavlink.MAVLink_message:
        """The next HEARTBEAT of the autopilot (component 1)."""
        return self.wait_type("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout_s)

    @property
    def mode(self) -> int:
        return int(self.latest["HEARTBEAT"].custom_mode)

    @property
    def armed(self) -> bool:
        return bool(self.latest["HEARTBEAT"].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_gps_fix(self, timeout_s: float = 30.0) -> mavlink.MAVLink_message:
        return self.wait_type("GPS_RAW_INT", lambda m: m.fix_type >= 3, timeout_s)

    def wait_statustext(self, prefix: str, timeout_s: float = 30.0, since: int = 0) -> str:
        """The first STATUSTEXT (from index ``since`` of ``statustexts``) starting with prefix."""
        deadline = time.monotonic() + timeout_s
        while True:
            for text in self.statustexts[since:]:
                if text.startswith(prefix):
                    return text
            if time.monotonic() > deadline:
                raise TimeoutError(f"no STATUSTEXT {prefix!r} within {timeout_s} s wall")
            self.pump(0.2)

    def sim_wait(
        self,
        seconds: float,
        on_message: Callable[["GroundStation", mavlink.MAVLink_message], None] | None = None,
        wall_timeout_s: float = 120.0,
    ) -> None:
        """Let ``seconds`` of simulation time pass (as the vehicle's messages tell it)."""
        t0 = self.sim_s
        self.until(lambda g: g.sim_s - t0 >= seconds, seconds + 1.0, on_message, wall_timeout_s)

    def position_target(
        self,
        type_mask: int,
        pos: Sequence[float] = (0.0, 0.0, 0.0),
        vel: Sequence[float] = (0.0, 0.0, 0.0),
        acc: Sequence[float] = (0.0, 0.0, 0.0),
        yaw: float = 0.0,
        yaw_rate: float = 0.0,
        frame: int = mavlink.MAV_FRAME_LOCAL_NED,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED to the autopilot."""
        self.conn.mav.set_position_target_local_ned_send(
            self.sim_s_ms, 1, 1, frame, type_mask, *pos, *vel, *acc, yaw, yaw_rate
        )

    @property
    def sim_s_ms(self) -> int:
        return self.time_boot_ms & 0xFFFFFFFF

    def local_ned(self) -> tuple[float, float, float]:
        m = self.latest["LOCAL_POSITION_NED"]
        return float(m.x), float(m.y), float(m.z)

    def speed(self) -> float:
        m = self.latest["LOCAL_POSITION_NED"]
        return math.sqrt(m.vx * m.vx + m.vy * m.vy + m.vz * m.vz)

    def take_off(self, alt_m: float, sim_timeout_s: float = 20.0) -> float:
        """GUIDED, arm, take off and wait until within 0.5 m of ``alt_m``; the sim time taken."""
        self.wait_gps_fix()
        assert self.set_mode(4) == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m) == 0
        self.wait_type("LOCAL_POSITION_NED")
        return self.until(lambda g: abs(-g.local_ned()[2] - alt_m) < 0.5, sim_timeout_s)

    def close(self) -> None:
        self.conn.close()


def ground_station() -> GroundStation:
    conn = mavutil.mavlink_connection(
        "udpin:127.0.0.1:0", source_system=255, source_component=190, dialect="ardupilotmega"
    )
    bind_exclusively(conn)  # a port no other test shares
    return GroundStation(conn)


def companion(
    *args: str, timeout: float = 300.0, cwd: pathlib.Path = REPO
) -> subprocess.CompletedProcess[str]:
    """``python -m companion ARGS`` to its end, its output captured (run from the repository
    unless ``cwd`` says otherwise)."""
    return subprocess.run(
        [sys.executable, "-m", "companion", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def free_udp_port() -> int:
    """A loopback UDP port free now (for a companion's udpin that the SITL sends to)."""
    probe = ground_station()
    port = probe.port
    probe.close()
    return port


@dataclass
class SitlProcess:
    proc: subprocess.Popen[bytes]
    log_dir: pathlib.Path
    output: pathlib.Path
    """Where its stdout and stderr go: a file, since a pipe nobody reads would block it."""

    def stop(self) -> str:
        """Stop it (SIGTERM, as a user's Ctrl-C) and return everything it printed."""
        child.stop(self.proc)
        return self.output.read_text(errors="replace") if self.output.exists() else ""


def processes_naming(marker: str, argument: str | None = None) -> list[int]:
    """Live processes whose command line holds ``marker`` (and, if given, ``argument`` as one
    of its arguments): what a test started, to check that none is left."""
    pids = []
    for entry in pathlib.Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().split()[2]
        except OSError:
            continue
        named = argument is None or argument.encode() in cmd
        if named and any(marker.encode() in c for c in cmd) and state != "Z":
            pids.append(int(entry.name))
    return pids


@contextmanager
def sitl(
    tmp: pathlib.Path,
    outs: Sequence[str],
    *,
    speedup: float = 10.0,
    world: pathlib.Path | None = None,
    extra: Sequence[str] = (),
) -> Iterator[SitlProcess]:
    """Start ``python -m sitl`` sending to ``outs``; always stopped on exit."""
    args = [sys.executable, "-m", "sitl", "--speedup", str(speedup), "--log-dir", str(tmp / "sitl")]
    for o in outs:
        args += ["--out", o]
    if world is not None:
        args += ["--world", str(world)]
    args += list(extra)
    tmp.mkdir(parents=True, exist_ok=True)
    output = tmp / f"sitl-{len(list(tmp.glob('sitl-*.out')))}.out"
    with output.open("wb") as out:
        proc = subprocess.Popen(args, cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
    handle = SitlProcess(proc, tmp / "sitl", output)
    try:
        yield handle
    finally:
        handle.stop()
