"""A small pymavlink ground station for the end-to-end tests, and SITL process management.

Every wait is for a message or a state, bounded by a wall-clock timeout so that a broken
build fails instead of hanging; the simulation's own clock comes from the messages.
"""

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

REPO = pathlib.Path(__file__).resolve().parents[2]


@dataclass
class GroundStation:
    """A pymavlink connection listening where the SITL sends, with the latest of each message."""

    conn: mavutil.mavfile
    latest: dict[str, mavlink.MAVLink_message] = field(default_factory=dict)
    statustexts: list[str] = field(default_factory=list)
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

    def close(self) -> None:
        self.conn.close()


def ground_station() -> GroundStation:
    conn = mavutil.mavlink_connection(
        "udpin:127.0.0.1:0", source_system=255, source_component=190, dialect="ardupilotmega"
    )
    return GroundStation(conn)


@dataclass
class SitlProcess:
    proc: subprocess.Popen[str]
    log_dir: pathlib.Path

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        out = self.proc.stdout.read() if self.proc.stdout else ""
        return out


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
    proc = subprocess.Popen(
        args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    handle = SitlProcess(proc, tmp / "sitl")
    try:
        yield handle
    finally:
        handle.stop()
