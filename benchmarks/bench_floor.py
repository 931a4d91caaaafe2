"""The least a ``companion sim --fast`` mission can cost in this design, against what it costs.

    python -m benchmarks.bench_floor [--seed 1]

Flies one lockstep mission on the default avalanche (as ``bench_mission``), then measures on
this machine, in the same run, what that mission's own work costs done alone with nothing
around it:

- the vehicle (the compiled 400 Hz loop and the 50 Hz autopilot, no MAVLink) flying setpoints
  for as long as the mission flew: ``bench_vehicle``'s pattern, best of nine;
- one lockstep round trip for each of the mission's frames: a datagram to another process
  and its answer, over loopback UDP, both ends blocked in ``recv`` (no ``select``, no work);
- every message of the mission's tlog encoded once (``avalanche.mavframes.encode_frame``) and
  decoded once (``parse_datagram``, in datagrams as the programs send them: a lockstep frame's
  messages each way, up to 1,400 bytes), and written once to a tlog;
- one Ruckig step for each setpoint the companion sent (a steady target, the cheap case).

Their sum is the floor: the wall time of a mission whose every other line of code (the
autopilot's MAVLink server, telemetry, the companion's decoder, its mission tick, the fits, the
coverage, the report) cost nothing. Issue 10's goal of 200x real time is a wall time of the
mission's seconds / 200; the floor says how much of that the design's fixed work leaves.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import ruckig
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche.mavframes import encode_frame, parse_datagram
from benchmarks import bench_vehicle
from companion.config import load_search_config
from companion.lockstep import SimRequest, simulate
from companion.tlog import TlogWriter, read_tlog
from companion.vehicle import COMPANION_COMPID, DATAGRAM_BYTES

GOAL = 200.0
ROUND_TRIPS = 5000
REPEATS = 5
ECHO = (
    "import socket, sys\n"
    "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
    "s.bind(('127.0.0.1', 0))\n"
    "print(s.getsockname()[1], flush=True)\n"
    "while True:\n"
    "    data, peer = s.recvfrom(2048)\n"
    "    if not data:\n"
    "        break\n"
    "    s.sendto(data, peer)\n"
)


def _best(work: Callable[[], None], repeats: int = REPEATS) -> float:
    """The fastest of ``repeats`` runs of ``work``, seconds (timeit's reading)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - t0)
    return best


def _round_trip_s() -> float:
    """One datagram to another process and its answer, seconds."""
    child = subprocess.Popen(
        [sys.executable, "-c", ECHO], stdout=subprocess.PIPE, text=True, close_fds=True
    )
    try:
        assert child.stdout is not None
        port = int(child.stdout.readline())
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.connect(("127.0.0.1", port))
        ping = bytes(30)  # a TIMESYNC frame's size

        def trips() -> None:
            for _ in range(ROUND_TRIPS):
                s.send(ping)
                s.recv(2048)

        trips()  # both ends warmed up
        per = _best(trips) / ROUND_TRIPS
        s.send(b"")
        s.close()
        return per
    finally:
        child.wait(5)


def _datagrams(frames: list[bytes], up: list[bool]) -> list[bytes]:
    """The frames as the programs send them: each run of one direction in the tlog's order (a
    lockstep frame's messages) in datagrams of at most DATAGRAM_BYTES."""
    out: list[bytes] = []
    chunk, last = bytearray(), None
    for f, u in zip(frames, up, strict=True):
        if chunk and (u != last or len(chunk) + len(f) > DATAGRAM_BYTES):
            out.append(bytes(chunk))
            chunk = bytearray()
        chunk += f
        last = u
    if chunk:
        out.append(bytes(chunk))
    return out


def _mavlink_s(messages: list[mavlink.MAVLink_message], tmp: pathlib.Path) -> dict[str, float]:
    """Encode, decode and tlog-write each of the mission's messages once, seconds."""
    encoders = {
        key: mavlink.MAVLink(None, *key)
        for key in {(m.get_srcSystem(), m.get_srcComponent()) for m in messages}
    }
    pairs = [(m, encoders[m.get_srcSystem(), m.get_srcComponent()]) for m in messages]
    frames = [encode_frame(m, mav) for m, mav in pairs]
    up = [m.get_srcComponent() == COMPANION_COMPID for m in messages]
    datagrams = _datagrams(frames, up)

    def encode() -> None:
        for m, mav in pairs:
            encode_frame(m, mav)

    def decode() -> None:
        mav = mavlink.MAVLink(None)
        mav.robust_parsing = True
        for d in datagrams:
            parse_datagram(mav, d)

    def write() -> None:
        tlog = TlogWriter(tmp / "floor.tlog", start_unix_us=0)
        for i, f in enumerate(frames):
            tlog.write(i, f)
        tlog.close()

    return {
        "encode_s": _best(encode),
        "decode_s": _best(decode),
        "tlog_s": _best(write),
        "datagrams": len(datagrams),
    }


def _ruckig_step_s() -> float:
    """One control period's Ruckig step towards a steady target, seconds."""
    otg, inp, out = ruckig.Ruckig(3, 0.04), ruckig.InputParameter(3), ruckig.OutputParameter(3)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [8.0] * 3, [3.0] * 3, [6.0] * 3
    steps = 5000

    def run() -> None:
        inp.current_position = [0.0, 0.0, -20.0]
        inp.current_velocity = inp.current_acceleration = [0.0, 0.0, 0.0]
        inp.target_position = [5000.0, 3000.0, -20.0]
        for _ in range(steps):
            otg.update(inp, out)
            out.pass_to_input(inp)

    return _best(run) / steps


def run(seed: int = 1) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = pathlib.Path(tmp) / "run"
        t0 = time.perf_counter()
        result = simulate(SimRequest(config=load_search_config(None), out_dir=out_dir, seed=seed))
        wall = time.perf_counter() - t0
        sim_s = result.mission.record.track[-1][0]
        messages = [m.msg for m in read_tlog(out_dir / "flight.tlog")]
        mav = _mavlink_s(messages, pathlib.Path(tmp))
    counts: dict[str, int] = {}
    for m in messages:
        key = f"{m.get_type()} {'up' if m.get_srcComponent() == COMPANION_COMPID else 'down'}"
        counts[key] = counts.get(key, 0) + 1
    frames = counts.get("TIMESYNC up", 0)
    steps = counts.get("SET_POSITION_TARGET_LOCAL_NED up", 0)
    vehicle = bench_vehicle._vehicle_rate(bench_vehicle._pattern)["best_sim_per_wall"]
    floor = {
        "vehicle_s": sim_s / vehicle,
        "round_trips_s": frames * _round_trip_s(),
        "encode_s": mav["encode_s"],
        "decode_s": mav["decode_s"],
        "tlog_s": mav["tlog_s"],
        "ruckig_s": steps * _ruckig_step_s(),
    }
    total = sum(floor.values())
    return {
        "seed": seed,
        "outcome": result.report.outcome,
        "sim_s": round(sim_s, 1),
        "wall_s": round(wall, 2),
        "sim_per_wall": round(sim_s / wall, 1),
        "messages": len(messages),
        "datagrams_floor": mav["datagrams"],
        "frames": frames,
        "setpoints": steps,
        "floor_s": {k: round(v, 3) for k, v in floor.items()},
        "floor_total_s": round(total, 3),
        "floor_sim_per_wall": round(sim_s / total, 1),
        "goal_wall_s": round(sim_s / GOAL, 3),
        "goal_left_s": round(sim_s / GOAL - total, 3),
        "wall_over_floor": round(wall / total, 2),
    }


def _table(r: dict[str, Any]) -> str:
    f = r["floor_s"]
    rows = [
        (f"vehicle alone, {r['sim_s']:.0f} s flying setpoints", f["vehicle_s"]),
        (f"lockstep round trips, {r['frames']:,}", f["round_trips_s"]),
        (f"MAVLink encoding, {r['messages']:,} messages", f["encode_s"]),
        (f"MAVLink decoding, {r['datagrams_floor']:,} datagrams", f["decode_s"]),
        (f"tlog writing, {r['messages']:,} messages", f["tlog_s"]),
        (f"Ruckig steps, {r['setpoints']:,}", f["ruckig_s"]),
    ]
    lines = [
        f"seed {r['seed']}: {r['outcome']}, {r['sim_s']:.0f} s of mission in {r['wall_s']:.1f} s "
        f"({r['sim_per_wall']:.1f}x real time)",
        "the floor: the mission's fixed work alone, measured now",
        *(f"  {name:<44} {s:7.3f} s" for name, s in rows),
        f"  {'sum':<44} {r['floor_total_s']:7.3f} s = {r['floor_sim_per_wall']:.0f}x real time",
        f"issue 10's {GOAL:.0f}x is {r['goal_wall_s']:.2f} s of wall time: the floor leaves "
        f"{r['goal_left_s']:.2f} s for everything else; the mission took "
        f"{r['wall_over_floor']:.1f}x its floor",
    ]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench_floor")
    p.add_argument("--seed", type=int, default=1)
    r = run(p.parse_args().seed)
    print(_table(r))
    print(json.dumps(r, indent=2))


if __name__ == "__main__":
    main()
