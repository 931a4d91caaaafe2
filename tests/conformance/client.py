"""The conformance scripts' ground station: one pymavlink link, timed by the vehicle's clock.

The same client flies ArduPilot's ArduCopter SITL and the bundled SITL. Its clock is the
vehicle's own: the largest ``time_boot_ms`` the autopilot (system 1, component 1) has sent.
Everything it does is paced by that clock — setpoint streams (one message every period of
simulated time), waits, its own 1 Hz GCS heartbeat — so that a busy machine slows the flight
instead of changing what the vehicle is asked to do. Every wait is bounded by a wall-clock
guard too, so that a vehicle that stops talking fails the script instead of hanging it.

Every message the autopilot sends is kept in :attr:`Client.records` (a JSON-ready dict per
message, ``_t`` the client's clock in seconds when it arrived), together with the scripts'
marks (``{"mark": name, "t": seconds, ...}``): that is the log :mod:`tests.conformance.metrics`
reads.
"""

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.peer import bind_exclusively

GCS_SYSID = 255
GCS_COMPID = 190
MAV_FRAME_LOCAL_NED = 1
WALL_FLOOR_S = 20.0
"""Wall seconds every wait may take beyond what its simulated time needs at the speed-up."""


class ScriptError(RuntimeError):
    """A script could not go on: a wait timed out, a command was refused."""


@dataclass
class Stream:
    """A setpoint message resent every ``period_s`` of simulated time until ``until_s``."""

    send: Callable[[float], None]
    """Sends one message; its argument is the client's clock (s)."""
    period_s: float
    until_s: float
    next_s: float
    name: str
    sent: int = 0
    first_s: float | None = None
    last_s: float | None = None


@dataclass
class Client:
    """A ground station (255/190) on ``udpin:127.0.0.1:<free port>``."""

    conn: Any
    speedup: float = 5.0
    records: list[dict[str, Any]] = field(default_factory=list)
    latest: dict[str, Any] = field(default_factory=dict)
    texts: list[tuple[float, str]] = field(default_factory=list)
    t_ms: int = 0
    stream: Stream | None = None
    handlers: list[Callable[[Any], None]] = field(default_factory=list)
    """Called with every message of the autopilot (the mission upload answers requests)."""
    state: dict[str, Any] = field(default_factory=dict)
    """What one script leaves for the next: ground height, home, ..."""
    _next_heartbeat_s: float = 0.0
    _wall0: float = field(default_factory=time.monotonic)

    @classmethod
    def open(cls, speedup: float) -> "Client":
        conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0",
            source_system=GCS_SYSID,
            source_component=GCS_COMPID,
            dialect="ardupilotmega",
        )
        bind_exclusively(conn)  # a port no other test shares
        return cls(conn, speedup)

    @property
    def port(self) -> int:
        return int(self.conn.port.getsockname()[1])

    @property
    def t(self) -> float:
        """The vehicle's clock, seconds."""
        return self.t_ms / 1000.0

    def close(self) -> None:
        self.conn.close()

    # --- the log -----------------------------------------------------------------------------

    def mark(self, name: str, **data: Any) -> None:
        self.records.append({"mark": name, "t": self.t, **data})

    # --- receiving ---------------------------------------------------------------------------

    def pump(self, timeout_s: float = 0.05) -> Any:
        """Receive at most one message; keep it; send what is due (heartbeat, stream)."""
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if msg is not None and msg.get_type() != "BAD_DATA":
            self._note(msg)
        else:
            msg = None
        self._send_due()
        return msg

    def _note(self, msg: Any) -> None:
        if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
            return
        mtype = msg.get_type()
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None:
            self.t_ms = max(self.t_ms, int(tb))
        self.latest[mtype] = msg
        rec = msg.to_dict()
        rec["_t"] = self.t
        self.records.append(rec)
        if mtype == "STATUSTEXT":
            self.texts.append((self.t, str(msg.text)))
        for handler in list(self.handlers):
            handler(msg)

    def _send_due(self) -> None:
        if self.t_ms == 0 or self.t >= self._next_heartbeat_s:
            self.conn.mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            self._next_heartbeat_s = self.t + 1.0
        st = self.stream
        if st is None or self.t_ms == 0:
            return
        if self.t >= st.until_s:
            self.mark(f"stream.end.{st.name}", sent=st.sent, first=st.first_s, last=st.last_s)
            self.stream = None
            return
        if self.t >= st.next_s:
            st.send(self.t)
            st.sent += 1
            st.first_s = self.t if st.first_s is None else st.first_s
            st.last_s = self.t
            st.next_s += st.period_s
            if st.next_s <= self.t:  # fell behind: keep the period, not a burst
                st.next_s = self.t + st.period_s

    # --- waiting -----------------------------------------------------------------------------

    def wait(
        self,
        cond: Callable[[], bool],
        sim_s: float,
        what: str,
        wall_s: float | None = None,
    ) -> float:
        """Pump until ``cond()``; the simulated time it took. ScriptError after ``sim_s`` of
        simulated time or ``wall_s`` of wall time (default: what the speed-up needs, plus
        WALL_FLOOR_S)."""
        t0 = self.t
        wall = wall_s if wall_s is not None else sim_s / self.speedup * 3.0 + WALL_FLOOR_S
        deadline = time.monotonic() + wall
        while True:
            if cond():
                return self.t - t0
            if self.t - t0 > sim_s:
                raise ScriptError(f"{what}: not within {sim_s:g} s of simulated time")
            if time.monotonic() > deadline:
                raise ScriptError(f"{what}: not within {wall:.0f} s of wall time")
            self.pump()

    def run_for(self, sim_s: float) -> None:
        """Let ``sim_s`` of simulated time pass (streams keep going)."""
        t_end = self.t + sim_s
        self.wait(lambda: self.t >= t_end, sim_s + 1.0, f"{sim_s:g} s of flight")

    def wait_stream(self) -> None:
        """Until the running stream has ended."""
        st = self.stream
        if st is None:
            return
        self.wait(lambda: self.stream is None, st.until_s - self.t + 2.0, f"stream {st.name}")

    def first_heartbeat(self, wall_s: float = 60.0) -> None:
        """Until the autopilot's first HEARTBEAT (ArduCopter sends nothing with a time stamp
        before its streams are asked for: the clock starts with them)."""
        self.wait(lambda: "HEARTBEAT" in self.latest, math.inf, "the vehicle's HEARTBEAT", wall_s)

    # --- commands ----------------------------------------------------------------------------

    def command(self, command: int, *params: float, sim_s: float = 3.0) -> int:
        """COMMAND_LONG to the autopilot; its COMMAND_ACK result (sent again if unanswered)."""
        p = [*params] + [0.0] * (7 - len(params))
        for _ in range(3):
            acks: list[int] = []

            def on_ack(msg: Any, acks: list[int] = acks) -> None:
                if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                    acks.append(int(msg.result))

            def acked(acks: list[int] = acks) -> bool:
                return bool(acks)

            self.handlers.append(on_ack)
            self.conn.mav.command_long_send(1, 1, command, 0, *p)
            try:
                self.wait(acked, sim_s, f"COMMAND_ACK {command}")
            except ScriptError:
                continue
            finally:
                self.handlers.remove(on_ack)
            return acks[0]
        raise ScriptError(f"command {command}: no COMMAND_ACK")

    def set_interval(self, msg_id: int, hz: float) -> None:
        result = self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise ScriptError(f"SET_MESSAGE_INTERVAL {msg_id}: result {result}")

    def set_mode(self, mode: int, tries: int = 1, retry_s: float = 1.0) -> None:
        """DO_SET_MODE; tried ``tries`` times, ``retry_s`` of simulated time apart."""
        result = -1
        for i in range(tries):
            result = self.command(
                mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode
            )
            if result == mavlink.MAV_RESULT_ACCEPTED:
                self.wait(lambda: self.mode == mode, 3.0, f"HEARTBEAT in mode {mode}")
                return
            if i + 1 < tries:
                self.run_for(retry_s)
        raise ScriptError(f"mode {mode} refused (result {result}): {self.recent_texts()}")

    def recent_texts(self, n: int = 3) -> list[str]:
        return [t for _, t in self.texts[-n:]]

    def send_target(
        self,
        mask: int,
        pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
        vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
        acc: tuple[float, float, float] = (0.0, 0.0, 0.0),
        frame: int = MAV_FRAME_LOCAL_NED,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (yaw and yaw rate as the mask says)."""
        self.conn.mav.set_position_target_local_ned_send(
            self.t_ms & 0xFFFFFFFF, 1, 1, frame, mask, *pos, *vel, *acc, 0.0, 0.0
        )

    def start_stream(
        self, name: str, send: Callable[[float], None], rate_hz: float, duration_s: float
    ) -> None:
        """Send ``send(t)`` now and every 1/rate_hz of simulated time for ``duration_s``."""
        if self.stream is not None:
            self.mark(f"stream.end.{self.stream.name}", sent=self.stream.sent)
        self.stream = Stream(send, 1.0 / rate_hz, self.t + duration_s, self.t, name)
        self._send_due()

    # --- state -------------------------------------------------------------------------------

    @property
    def mode(self) -> int:
        hb = self.latest.get("HEARTBEAT")
        return -1 if hb is None else int(hb.custom_mode)

    @property
    def armed(self) -> bool:
        hb = self.latest.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def ned(self) -> tuple[float, float, float]:
        m = self.latest.get("LOCAL_POSITION_NED")
        if m is None:
            raise ScriptError("no LOCAL_POSITION_NED yet")
        return float(m.x), float(m.y), float(m.z)

    def vel(self) -> tuple[float, float, float]:
        m = self.latest["LOCAL_POSITION_NED"]
        return float(m.vx), float(m.vy), float(m.vz)

    def speed(self) -> float:
        return math.sqrt(sum(v * v for v in self.vel()))
