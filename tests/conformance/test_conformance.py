"""The short plan on both vehicles: what a user would notice (issue 8 item 7).

The same scripted commands (tests/conformance/scripted.py, plan ``short``: take-off, a
mask-3523 setpoint, a setpoint stream that stops, a setpoint 99,999 m away, LAND) are flown on
ArduPilot's ArduCopter 4.6.3 SITL (inside a loopback-only network namespace; skipped, saying
why, where the binary or the namespace is not available) and on the bundled SITL, both at the
same time, and both are held to the same user-visible facts. Every figure is read from the
vehicle's own messages on its own clock, so a busy machine only slows the flights; the
comparison against ArduCopter's figures (the 15 % rule) is the bench's job
(``make conformance``), not this test's.
"""

import math
import pathlib
import subprocess
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from tests.conformance import drive, metrics, netns, scripted

SPEEDUP = 8.0
"""Both SITLs gave the same figures at 5x and 8x; about 20 s of wall time each, flown together."""
WALL_GUARD_S = 600.0
"""A flight killed (with its vehicle) after this much wall time: a guard against a hang only."""
PLAN = scripted.PLANS["short"]
SPEED_MARGIN_M_S = 0.5
"""Over WPNAV_SPEED: ArduCopter itself peaks at 10.2 m/s on its way to a far target."""
MAV_LANDED_STATE_ON_GROUND = 1

SKIP = netns.skip_reason()
VEHICLES = [
    pytest.param("arducopter", marks=pytest.mark.skipif(SKIP is not None, reason=str(SKIP))),
    "bundled",
]
pytestmark = pytest.mark.xdist_group("conformance")
"""One worker flies both vehicles once (make test runs pytest with --dist loadgroup)."""


@dataclass
class Flight:
    vehicle: str
    proc: subprocess.CompletedProcess[str]
    header: dict[str, Any] | None
    log: metrics.FlightLog | None

    def require(self) -> metrics.FlightLog:
        assert self.proc.returncode == 0 and self.log is not None, (
            f"{self.vehicle}: the drive failed ({self.proc.returncode}):\n"
            f"{self.proc.stdout[-1000:]}\n{self.proc.stderr[-3000:]}"
        )
        return self.log


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Flight]:
    """The short plan flown on every available vehicle, all at once; every process started
    (drivers and vehicles) is stopped before this returns, also when it fails."""
    tmp = tmp_path_factory.mktemp("conformance")
    kinds = ["bundled"] if SKIP is not None else ["arducopter", "bundled"]
    logs = {k: tmp / f"{k}.jsonl" for k in kinds}
    args = {
        k: ["--plan", "short", "--speedup", f"{SPEEDUP:g}", "--log", str(logs[k])] for k in kinds
    }
    procs: dict[str, subprocess.Popen[str]] = {}
    done: dict[str, subprocess.CompletedProcess[str]] = {}
    try:
        for k in kinds:
            procs[k] = drive.start(k, args[k])
        for k in kinds:
            done[k] = netns.finish(procs[k], WALL_GUARD_S)
    finally:
        for p in procs.values():
            netns.kill(p)
    out = {}
    for k in kinds:
        header, log = None, None
        if logs[k].is_file():
            header, records = drive.read_log(pathlib.Path(logs[k]))
            log = metrics.FlightLog(records)
        out[k] = Flight(k, done[k], header, log)
    return out


@pytest.fixture(params=VEHICLES)
def flight(request: pytest.FixtureRequest, flights: dict[str, Flight]) -> Flight:
    return flights[request.param]


def _marks(log: metrics.FlightLog, script: str, *events: str) -> list[dict[str, Any]]:
    found = [log.mark(f"{script}.{e}") for e in events]
    assert all(m is not None for m in found), f"{script}: marks {events} not all in the log"
    return [m for m in found if m is not None]


def test_the_short_plan_is_flown_to_the_end(flight: Flight) -> None:
    flight.require()
    assert flight.header is not None
    assert flight.header["error"] is None
    assert flight.header["flown"] == list(PLAN)


def test_a_setpoint_99999_m_away_never_exceeds_wpnav_speed(flight: Flight) -> None:
    log = flight.require()
    start, brake, end = _marks(log, "far_setpoint", "start", "brake", "end")
    limit = metrics.WPNAV_SPEED_M_S + SPEED_MARGIN_M_S
    # Not on the way there, nor anywhere else in the flight.
    assert float(np.max(np.hypot(log.vx, log.vy))) <= limit
    assert float(np.max(np.abs(log.vz))) <= limit
    idx = log.window(start["t"], brake["t"])
    # It does head for the target (north), at WPNAV_SPEED once it has got going ...
    cruise = log.hspeed(idx)[log.t[idx] >= brake["t"] - 10.0]
    assert float(np.min(cruise)) >= metrics.WPNAV_SPEED_M_S - SPEED_MARGIN_M_S
    assert float(log.x[idx][-1] - start["x0"]) > 150.0
    assert float(np.max(np.abs(log.y[idx] - start["y0"]))) < 1.0
    assert float(np.max(np.abs(log.z[idx] - start["z0"]))) < 1.0
    # ... and BRAKE, then GUIDED, leave it hovering.
    tail = log.window(end["t"] - 1.0, end["t"])
    assert float(np.max(log.hspeed(tail))) < 0.5


def test_mask_3523_is_flown_velocity_only(flight: Flight) -> None:
    log = flight.require()
    start, stop = _marks(log, "mask_3523", "start", "stop")
    idx = log.window(start["t"], stop["t"])
    # z (20 m higher) ignored: the height is held ...
    assert float(np.max(np.abs(log.z[idx] - start["z0"]))) < 1.0
    # ... and the velocity flown: 2 m/s north, nothing east.
    late = idx[log.t[idx] >= stop["t"] - 2.0]
    assert abs(float(np.mean(log.vx[late])) - start["v"]) < 0.3
    assert float(np.max(np.abs(log.vy[idx]))) < 0.3


def test_a_setpoint_timeout_stops_the_vehicle(flight: Flight) -> None:
    log = flight.require()
    start, last, end = _marks(log, "guided_timeout", "start", "last_sent", "end")
    moving = log.window(last["last"] - 1.0, last["last"])
    assert float(np.mean(log.hspeed(moving))) > 0.8 * start["v"]
    after = log.window(last["last"], end["t"])
    # Stopped: within 10 s of simulated time of the last setpoint, having gone on for no more
    # than GUID_TIMEOUT (3 s) and a braking distance.
    rest = log.window(end["t"] - 2.0, end["t"])
    assert float(np.max(log.hspeed(rest))) < 0.3
    assert float(log.x[after][-1] - log.x[after][0]) < 20.0
    assert float(np.max(np.abs(log.z[after] - start["z0"]))) < 1.0


def test_land_ends_disarmed_on_the_ground(flight: Flight) -> None:
    log = flight.require()
    start, disarmed, end = _marks(log, "land", "start", "disarmed", "end")
    beats = log.messages("HEARTBEAT", disarmed["t"], end["t"])
    assert beats, "no HEARTBEAT after the landing"
    assert not beats[-1]["base_mode"] & 128  # MAV_MODE_FLAG_SAFETY_ARMED
    states = log.messages("EXTENDED_SYS_STATE", disarmed["t"], end["t"])
    assert states, "no EXTENDED_SYS_STATE after the landing"
    assert states[-1]["landed_state"] == MAV_LANDED_STATE_ON_GROUND
    rest = log.window(disarmed["t"], end["t"])
    # On the ground it took off from (flat in both worlds), and still.
    assert abs(float(log.z[rest][-1]) - start["ground_z"]) < 0.5
    assert float(np.max(np.abs(log.vz[rest]))) < 0.2
    assert float(np.max(log.hspeed(rest))) < 0.2


def test_every_response_metric_is_a_finite_number(flight: Flight) -> None:
    log = flight.require()
    rows = metrics.analyse(log.records)
    assert {m.script for m in rows} == set(PLAN)
    missing = [f"{m.script}: {m.name}" for m in rows if m.value is None]
    assert not missing, missing
    assert all(m.value is not None and math.isfinite(m.value) for m in rows)
