"""How fast the SITL simulates: simulated seconds per wall second, on one core.

Run ``python -m benchmarks.bench_vehicle``. The figures:

- ``hover``: the Vehicle alone (physics at 400 Hz, autopilot at 50 Hz, sensors at 10 Hz; no
  MAVLink) hovering at 10 m in GUIDED;
- ``hover_python``: the same with the 400 Hz loop in Python (``Vehicle(compiled=False)``, as
  an install without a C compiler runs it), and ``compiled_speedup``, the ratio of the two
  measured in this run;
- ``pattern``: the same vehicle flying a pattern of setpoints as a companion would send them,
  a position target at each corner of a 40 m square, then a 3 m/s velocity stream at 50 Hz;
- ``simulation``: the whole ``python -m sitl`` loop (``Simulation``: the hovering vehicle, the
  ARVA receiver, the default telemetry streams encoded and sent every frame) at ``speedup``
  infinity, with one ``udpout`` link to a local socket that nobody reads;
- ``simulation_fast_streams``: the same with LOCAL_POSITION_NED, ATTITUDE and
  POSITION_TARGET_LOCAL_NED at 50 Hz, as a companion asks for them.

Issue 10's goal is at least 500× real time for the vehicle alone.
"""

from __future__ import annotations

import json
import math
import socket
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import TerrainPlane
from sitl.autopilot import guided
from sitl.autopilot.modes import Mode
from sitl.mavlink_io import EndpointSpec
from sitl.sim import SimOptions, Simulation
from sitl.vehicle import COMPILED, PHYSICS_RATE_HZ, Vehicle
from sitl.world import build_world, load_world_config

SIM_SECONDS = 60.0
REPEATS = 3
VEHICLE_REPEATS = 9
"""The vehicle alone runs a tenth of a second a repeat: on a shared VM one slice lost to a
neighbour moves a repeat by half, so the vehicle's figures are the median of nine and the best
of nine (timeit's reading: the fastest run is the code's speed, the others that plus
interference)."""
HOME_ALT_M = 2600.0


def _flying(seed: int = 1, compiled: bool = True) -> Vehicle:
    v = Vehicle(
        terrain=TerrainPlane.flat(HOME_ALT_M),
        home_alt_m=HOME_ALT_M,
        rng=np.random.default_rng(seed),
        compiled=compiled,
    )
    v.run_for(2.5)  # GPS fix
    ap = v.autopilot
    for outcome in (ap.set_mode(Mode.GUIDED, v.time_s), ap.arm(v.time_s), ap.takeoff(10.0, 0.0)):
        if not outcome.ok:
            raise RuntimeError(f"cannot take off: {outcome.text}")
    v.run_for(12.0)
    return v


def _target(v: Vehicle, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)) -> None:
    est = v.estimate
    v.autopilot.set_guided_target(
        guided.decode_local(
            type_mask=mask,
            frame=guided.Frame.LOCAL_NED,
            pos=pos,
            vel=vel,
            acc=(0.0, 0.0, 0.0),
            yaw=0.0,
            yaw_rate=0.0,
            current_pos_ned_m=est.pos_ned_m,
            current_yaw_rad=est.yaw_rad,
        ),
        v.time_s,
    )


def _hover(v: Vehicle, seconds: float) -> None:
    v.run_for(seconds)


def _pattern(v: Vehicle, seconds: float) -> None:
    """Corners of a 40 m square, each until reached; then 3 m/s east, streamed at 50 Hz.

    Between two 50 Hz frames (the SITL's I/O frames, where a setpoint can arrive) the vehicle
    runs its eight ticks at once, as ``python -m sitl`` runs it."""
    corners = [(40.0, 0.0), (40.0, 40.0), (0.0, 40.0), (0.0, 0.0)]
    frame = v.outer_every
    end = v.clock.tick + v.clock.ticks(seconds)
    k = 0
    while v.clock.tick < end:
        leg = k % 5
        if leg < 4:
            n, e = corners[leg]
            _target(v, 3576, pos=(n, e, -10.0))
            while v.clock.tick < end and math.dist(v.state.pos_ned_m, (n, e, -10.0)) > 0.5:
                v.advance(frame)
        else:
            leg_end = min(end, v.clock.tick + v.clock.ticks(8.0))
            while v.clock.tick < leg_end:
                _target(v, 3527, vel=(0.0, 3.0, 0.0))
                v.advance(frame)
        k += 1


def _vehicle_rate(fly: Callable[[Vehicle, float], None], compiled: bool = True) -> dict[str, float]:
    runs = []
    for _ in range(VEHICLE_REPEATS):
        v = _flying(compiled=compiled)
        t0, c0 = time.perf_counter(), time.process_time()
        fly(v, SIM_SECONDS)
        runs.append((time.perf_counter() - t0, time.process_time() - c0))
    wall = statistics.median(w for w, _ in runs)
    cpu = statistics.median(c for _, c in runs)
    return {
        "sim_s": SIM_SECONDS,
        "wall_s": wall,
        "sim_per_wall": SIM_SECONDS / wall,
        "best_sim_per_wall": SIM_SECONDS / min(w for w, _ in runs),
        "sim_per_cpu": SIM_SECONDS / cpu,
        "us_per_tick": wall / (SIM_SECONDS * PHYSICS_RATE_HZ) * 1e6,
    }


COMPANION_STREAMS = (
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
)
"""Streams a companion asks for at 50 Hz (one per I/O frame) in the ``fast streams`` case."""


def _simulation_rate(fast_streams: bool) -> dict[str, float]:
    """The MAVLink server loop hovering at 10 m, sending to a socket nobody reads."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    world = build_world(load_world_config(), np.random.default_rng(1))
    runs = []
    sent = 0.0
    try:
        for _ in range(REPEATS):
            sim = Simulation(
                world,
                SimOptions(outs=(EndpointSpec("udpout", "127.0.0.1", port),), speedup=math.inf),
            )
            try:
                # Take off without MAVLink first: the figure is for a flying vehicle.
                v, ap = sim.vehicle, sim.autopilot
                v.run_for(2.5)
                ap.set_mode(Mode.GUIDED, v.time_s)
                ap.arm(v.time_s)
                ap.takeoff(10.0, v.time_s)
                v.run_for(12.0)
                if fast_streams:
                    for link in sim.links:
                        for msg_id in COMPANION_STREAMS:
                            link.intervals[msg_id] = sim.frame_ticks
                t_sim0, sent0 = v.time_s, sum(link.stats.sent for link in sim.links)
                t0, c0 = time.perf_counter(), time.process_time()
                sim.run(t_sim0 + SIM_SECONDS)  # run() stops at an absolute sim time
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                simulated = v.time_s - t_sim0
                runs.append((simulated / wall, simulated / cpu, wall))
                sent = (sum(link.stats.sent for link in sim.links) - sent0) / simulated
                if not (ap.armed and v.state.pos_d_m < -9.0):
                    raise RuntimeError("the benchmark vehicle is not flying")
            finally:
                sim.close()
    finally:
        sink.close()
    return {
        "sim_s": SIM_SECONDS,
        "wall_s": statistics.median(w for _, _, w in runs),
        "sim_per_wall": statistics.median(r for r, _, _ in runs),
        "sim_per_cpu": statistics.median(c for _, c, _ in runs),
        "messages_per_sim_s": sent,
    }


def run() -> dict[str, Any]:
    """All figures, as a JSON-ready dict: runs of 60 simulated seconds, medians (and the
    vehicle's best) of :data:`VEHICLE_REPEATS` or :data:`REPEATS`."""
    hover = _vehicle_rate(_hover)
    hover_python = _vehicle_rate(_hover, compiled=False)
    return {
        "physics_rate_hz": PHYSICS_RATE_HZ,
        "compiled": COMPILED,
        "hover": hover,
        "hover_python": hover_python,
        "compiled_speedup": hover["sim_per_wall"] / hover_python["sim_per_wall"],
        "pattern": _vehicle_rate(_pattern),
        "simulation": _simulation_rate(fast_streams=False),
        "simulation_fast_streams": _simulation_rate(fast_streams=True),
    }


def _print(results: dict[str, Any]) -> None:
    for name, what in (
        ("hover", "Vehicle, hovering"),
        ("hover_python", "the same, 400 Hz loop in Python"),
        ("pattern", "Vehicle, flying setpoints"),
        ("simulation", "Simulation, default streams"),
        ("simulation_fast_streams", "Simulation, 3 more at 50 Hz"),
    ):
        r = results[name]
        extra = (
            f", {r['us_per_tick']:.2f} µs per 400 Hz tick; best of {VEHICLE_REPEATS}: "
            f"{r['best_sim_per_wall']:.0f}×"
            if "us_per_tick" in r
            else f", {r['messages_per_sim_s']:.0f} messages per sim s"
        )
        print(
            f"{what:>32}: {r['sim_per_wall']:6.0f}× real time "
            f"({r['sim_s']:.0f} sim s in {r['wall_s']:.2f} s wall; "
            f"{r['sim_per_cpu']:.0f}× per CPU s){extra}"
        )
    if not results["compiled"]:
        print("(sitl._kernel is not built here: every figure is the Python loop's)")
    print(f"{'compiled loop':>32}: {results['compiled_speedup']:.2f}× the Python loop's speed")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    _print(run())
