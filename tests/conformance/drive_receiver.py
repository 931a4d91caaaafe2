"""Driver, inside a loopback-only namespace: the ARVA receiver node attached to ArduCopter.

    python -m tests.conformance.drive_receiver [--speedup K]

Starts ArduPilot's ArduCopter SITL with serial0 to a small ground station (this driver) and
serial1 to ``python -m sitl.receiver``; a second node with a world of another home goes on
serial2. Everything the receiver says reaches the ground station only through ArduCopter's own
routing. Prints one JSON object of what was seen (tests/conformance/test_receiver_arducopter.py
asserts on it): readings and their stamps against the vehicle's clock, their distance and flux
axis against the true geometry (SIM_STATE on the ground station's own link) on the ground and
during a take-off, the answers to marking, the refusal of the wrong home, the clean stop.
"""

import argparse
import contextlib
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, ned_from_geodetic
from tests.conformance.netns import HOME, REPO, ArduCopter

GS_PORT, NODE_PORT, STRANGER_PORT = 14540, 14541, 14542
TX_NE = (8.0, 0.0)
TX_DEPTH_M = 1.0
WORLD = f"""
realism: ideal
home: {{lat_deg: {HOME[0]}, lon_deg: {HOME[1]}, alt_m: {HOME[2]}}}
area:
  corners_ne_m: [[-20, -40], [-20, 40], [60, 40], [60, -40]]
transmitters:
  explicit:
    - {{ne_m: [{TX_NE[0]}, {TX_NE[1]}], depth_m: {TX_DEPTH_M}, moment_ned: [1, 0, 0]}}
"""
# The same avalanche 1 km further north: a receiver for it must not attach to this vehicle.
ELSEWHERE = WORLD.replace(f"lat_deg: {HOME[0]}", f"lat_deg: {HOME[0] + 0.009}")


WALL_GUARD_S = 60.0
"""Wall seconds any one wait may take before the driver gives up: far beyond what it needs on
an idle machine (everything is paced on the vehicle's clock), so that a busy one only slows it."""

KAPPA = 1.542
FINE_RANGE_M = 5.0


def _field_ned(rel: tuple[float, float, float], moment: tuple[float, float, float]) -> list[float]:
    """The dipole field H = (3 r (r.m) - r^2 m) / (4 pi r^5) at ``rel`` (transmitter minus
    receiver), A/m for 1 A m^2: written out here, independently of the product."""
    r2 = sum(c * c for c in rel)
    dot = sum(a * b for a, b in zip(rel, moment, strict=True))
    k = 1.0 / (4.0 * math.pi * r2 * r2 * math.sqrt(r2))
    return [(3.0 * dot * a - r2 * b) * k for a, b in zip(rel, moment, strict=True)]


def _rotation(q: tuple[float, ...]) -> list[list[float]]:
    """Body -> NED of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def _expected_distance(h_body: list[float]) -> float:
    """What a noiseless receiver reads (seed eq. 6-7): all three antennas below 5 m, the two
    horizontal ones beyond."""
    full = (KAPPA / (4.0 * math.pi * math.sqrt(sum(c * c for c in h_body)))) ** (1.0 / 3.0)
    if full < FINE_RANGE_M:
        return full
    return (KAPPA / (4.0 * math.pi * math.hypot(h_body[0], h_body[1]))) ** (1.0 / 3.0)


def _axis_error_deg(a: list[float], b: list[float]) -> float:
    na = math.sqrt(sum(c * c for c in a))
    nb = math.sqrt(sum(c * c for c in b))
    c = abs(sum(p * q for p, q in zip(a, b, strict=True))) / (na * nb)
    return math.degrees(math.acos(min(1.0, c)))


class Station:
    """The ground station on serial0: the vehicle's clock and true state, the node's output."""

    def __init__(self, tx_ned: tuple[float, float, float]) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{GS_PORT}", source_system=255, source_component=190
        )
        self.tx_ned = tx_ned
        self.clock_s = 0.0
        self.truth_history: list[tuple[float, tuple[float, ...], tuple[float, ...]]] = []
        self.readings: list[dict[str, Any]] = []
        self.node_heartbeats = 0
        self.node_texts: list[str] = []
        self.texts: list[str] = []
        self.acks: list[tuple[int, int, int]] = []
        self.heartbeat: Any = None
        self.alt_m = 0.0
        self._beat = 0.0

    def pump(self, timeout_s: float = 0.05) -> None:
        now = time.monotonic()
        if now - self._beat > 0.5:
            self._beat = now
            self.conn.mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        while msg is not None:
            self._note(msg, time.monotonic())
            msg = self.conn.recv_match(blocking=False)

    def _note(self, msg: Any, wall: float) -> None:
        mtype, comp = msg.get_type(), msg.get_srcComponent()
        if comp == 1:
            tb = getattr(msg, "time_boot_ms", None)
            if tb is not None:
                self.clock_s = max(self.clock_s, tb / 1000.0)
            if mtype == "HEARTBEAT":
                self.heartbeat = msg
            elif mtype == "SIM_STATE":
                where = Geodetic(msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt)
                pos = ned_from_geodetic(Geodetic(*HOME[:3]), where)
                q = (msg.q1, msg.q2, msg.q3, msg.q4)
                self.truth_history.append((self.clock_s, pos, q))
            elif mtype == "GLOBAL_POSITION_INT":
                self.alt_m = msg.relative_alt / 1000.0
            elif mtype == "STATUSTEXT":
                self.texts.append(msg.text)
        if mtype == "COMMAND_ACK":
            self.acks.append((msg.command, msg.result, comp))
        if comp == 158:
            if mtype == "HEARTBEAT":
                self.node_heartbeats += 1
            elif mtype == "STATUSTEXT":
                self.node_texts.append(msg.text)
            elif mtype == "DEBUG_FLOAT_ARRAY" and msg.name == "ARVA":
                self.readings.append(self._reading(msg, wall))

    def _reading(self, msg: Any, wall: float) -> dict[str, Any]:
        d = list(msg.data[:6])
        return {
            "t": msg.time_usec / 1e6,
            "wall": wall,
            "clock": self.clock_s,
            "us_rem_ms": msg.time_usec % 1000,
            "distance": d[0],
            "flux_body": d[1:4],
            "n": d[4],
            "channel": d[5],
        }

    def judged(self, readings: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """``readings`` against the true geometry at their stamps: done afterwards, against the
        whole true history, so that a reading which overtook its SIM_STATE (a busy machine)
        is still compared with the state of its own instant."""
        return [self._judge(r) for r in readings]

    def _judge(self, reading: dict[str, Any]) -> dict[str, Any]:
        out = dict(reading)
        t, d = out["t"], [out["distance"], *out.pop("flux_body")]
        near = min(self.truth_history, key=lambda s: abs(s[0] - t), default=None)
        if near is not None and d[0] > 0:
            pos, q = near[1], near[2]
            rel = (self.tx_ned[0] - pos[0], self.tx_ned[1] - pos[1], self.tx_ned[2] - pos[2])
            field = _field_ned(rel, (1.0, 0.0, 0.0))
            m = _rotation(q)
            flux_ned = [sum(m[i][j] * d[1 + j] for j in range(3)) for i in range(3)]
            h_body = [sum(m[j][i] * field[j] for j in range(3)) for i in range(3)]  # R^T H
            out["truth_dt"] = abs(near[0] - t)
            out["true_range"] = math.sqrt(sum(c * c for c in rel))
            out["expected_distance"] = _expected_distance(h_body)
            out["axis_error_deg"] = _axis_error_deg(flux_ned, field)
            out["height"] = -pos[2]
        return out

    def until(self, cond: Callable[[], bool], wall_s: float, what: str) -> None:
        deadline = time.monotonic() + wall_s
        while not cond():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}: not within {wall_s:.0f} s wall")
            self.pump()

    def command(self, command: int, *p: float, component: int = 1, wall_s: float = 10.0) -> int:
        """Send a COMMAND_LONG to (1, component); its ACK's result (from that component)."""
        params = list(p) + [0.0] * (7 - len(p))
        start = len(self.acks)
        self.conn.mav.command_long_send(1, component, command, 0, *params)

        def answer() -> int | None:
            return next((a[1] for a in self.acks[start:] if a[::2] == (command, component)), None)

        self.until(lambda: answer() is not None, wall_s, f"the answer to command {command}")
        result = answer()
        assert result is not None
        return result

    def insist(self, command: int, *p: float, wall_s: float = WALL_GUARD_S) -> None:
        """Send a command to the autopilot each second of vehicle time until it is accepted."""
        deadline = time.monotonic() + wall_s
        while self.command(command, *p) != mavlink.MAV_RESULT_ACCEPTED:
            if time.monotonic() > deadline:
                raise TimeoutError(f"command {command} refused: {self.texts[-3:]}")
            self.wait_vehicle(1.0, wall_s)

    def wait_vehicle(self, seconds: float, wall_s: float = WALL_GUARD_S) -> None:
        """Let ``seconds`` of the vehicle's time pass."""
        end = self.clock_s + seconds
        self.until(lambda: self.clock_s >= end, wall_s, f"{seconds:g} s of vehicle time")

    def set_interval(self, msg_id: int, hz: float) -> None:
        self.conn.mav.command_long_send(
            1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0
        )


def _node(
    world: pathlib.Path, port: int, tmp: pathlib.Path, name: str
) -> tuple[subprocess.Popen[str], pathlib.Path]:
    out = tmp / f"{name}.out"
    with out.open("w") as f:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sitl.receiver",
                "--vehicle",
                f"udpin:127.0.0.1:{port}",
                "--world",
                str(world),
                "--truth-out",
                str(tmp / f"{name}-truth.json"),
            ],
            cwd=REPO,
            stdout=f,
            stderr=subprocess.STDOUT,
            text=True,
        )
    return proc, out


def _stop(proc: subprocess.Popen[str], sig: int = signal.SIGINT) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return int(proc.returncode)


def _after(gs: Station, since: int, count: int) -> list[dict[str, Any]]:
    gs.until(lambda: len(gs.readings) >= since + count, WALL_GUARD_S, f"{count} readings")
    return gs.readings[since : since + count]


def drive(speedup: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="receiver-") as scratch:
        return _drive(speedup, pathlib.Path(scratch))


def _drive(speedup: float, tmp: pathlib.Path) -> dict[str, Any]:
    result: dict[str, Any] = {"speedup": speedup}
    (tmp / "world.yaml").write_text(WORLD)
    (tmp / "elsewhere.yaml").write_text(ELSEWHERE)
    serial = [f"udpclient:127.0.0.1:{p}" for p in (GS_PORT, NODE_PORT, STRANGER_PORT)]
    wall0 = time.monotonic()
    with ArduCopter(serial, speedup=speedup) as copter:
        gs = Station((TX_NE[0], TX_NE[1], TX_DEPTH_M))
        node, node_out = _node(tmp / "world.yaml", NODE_PORT, tmp, "node")
        stranger, stranger_out = _node(tmp / "elsewhere.yaml", STRANGER_PORT, tmp, "stranger")
        try:
            gs.until(lambda: gs.heartbeat is not None, WALL_GUARD_S, "ArduCopter's heartbeat")
            for msg_id in (mavlink.MAVLINK_MSG_ID_SIM_STATE, mavlink.MAVLINK_MSG_ID_ATTITUDE):
                gs.set_interval(msg_id, 50.0)
            gs.set_interval(mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10.0)
            # On the ground: readings through ArduCopter's routing, on its clock.
            ground = _after(gs, 0, 6)
            result["node_heartbeats"] = gs.node_heartbeats
            # The wrong home: refused, one line.
            with contextlib.suppress(TimeoutError):
                gs.until(lambda: stranger.poll() is not None, WALL_GUARD_S, "another home refused")
            result["stranger_exited"] = stranger.poll() is not None
            result["stranger_rc"] = _stop(stranger, signal.SIGTERM)
            result["stranger_out"] = stranger_out.read_text()
            # Marking through ArduCopter.
            result["mark_ack"] = gs.command(mavlink.MAV_CMD_USER_1, 1, component=158)
            after_mark = _after(gs, len(gs.readings), 2)
            texts = len(gs.node_texts)
            result["bad_mark_ack"] = gs.command(mavlink.MAV_CMD_USER_1, 9, component=158)
            gs.until(lambda: len(gs.node_texts) > texts, WALL_GUARD_S, "the refusal's text")
            result["bad_mark_text"] = gs.node_texts[-1]
            result["unmark_ack"] = gs.command(mavlink.MAV_CMD_USER_1, 0, 1, component=158)
            after_unmark = _after(gs, len(gs.readings), 2)
            # A take-off: the readings follow the geometry as the vehicle climbs.
            gs.until(lambda: any("is using GPS" in t for t in gs.texts), WALL_GUARD_S, "EKF GPS")
            result["ekf_gps_s"] = gs.clock_s
            gs.insist(mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
            gs.insist(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            since = len(gs.readings)
            gs.insist(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 6.0)
            gs.until(lambda: gs.alt_m > 5.5, WALL_GUARD_S, "6 m")
            climb = gs.readings[since:]
            gs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 9)
            result["node_rc"] = _stop(node)
            result["node_out"] = node_out.read_text()
            result["clock_wall"] = [gs.clock_s, time.monotonic()]
        finally:
            for p in (node, stranger):
                _stop(p, signal.SIGKILL)
        result["arducopter_alive_at_end"] = copter.proc.poll() is None
    for name, readings in (
        ("ground", ground),
        ("after_mark", after_mark),
        ("after_unmark", after_unmark),
        ("climb", climb),
    ):
        result[name] = gs.judged(readings)
    result["wall_s"] = time.monotonic() - wall0
    return result


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--speedup", type=float, default=8.0)
    args = p.parse_args()
    print(json.dumps(drive(args.speedup)))


if __name__ == "__main__":
    main()
