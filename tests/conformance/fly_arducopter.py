"""Driver, inside a loopback-only namespace: ``companion fly`` searches with ArduCopter 4.6.3.

    python -m tests.conformance.fly_arducopter --world W.yaml --search S.yaml --out-dir D
                                               [--seed N] [--speedup K] [--timeout S]

Starts ArduPilot's ArduCopter SITL at the world's home with serial0 to the companion
(``python -m companion fly``) and serial1 to the ARVA receiver (``python -m sitl.receiver``,
which writes the run's truth), waits for the companion to end, and prints one JSON object: the
outcome and the error of each estimate against the receiver's truth file, computed here from
the report's latitude, longitude and altitude (so independently of the companion's own local
frame and of its evaluation). Everything it starts is stopped when it ends, on an error, on
SIGINT or SIGTERM. Only inside a private network namespace
(:func:`tests.conformance.netns.run_in_netns`; :mod:`tests.conformance.mission` runs it).

Outputs in D: ``fly/`` (the companion's run folder: flight.tlog, report.json, ...),
``truth.json`` and ``nav_error.csv`` (the receiver's), ``companion.log``, ``receiver.log``,
``arducopter.log``.
"""

import argparse
import contextlib
import itertools
import json
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
from typing import Any

import yaml
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, ned_from_geodetic
from companion.tlog import read_tlog
from companion.vehicle import COMPANION_COMPID
from tests.conformance.netns import REPO, ArduCopter

COMPANION_PORT, RECEIVER_PORT = 14540, 14541
STOP_WAIT_S = 20.0
"""Wall seconds a stopped companion may take to land its report (it was asked to RTL)."""


class StoppedError(Exception):
    """SIGTERM (or SIGINT) arrived: stop everything and say so."""


def _raise_stopped(signum: int, frame: object) -> None:
    # Once: the cleanup that follows is bounded, and must not itself be interrupted.
    _ignore_stops()
    raise StoppedError(signal.Signals(signum).name)


def _ignore_stops() -> None:
    """From here on SIGTERM and SIGINT change nothing: the cleanup runs to its end (each of its
    waits is bounded; the caller's guard kills the process group after its grace)."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def world_home(world: pathlib.Path) -> tuple[float, float, float, float]:
    """The world's home as ArduCopter's ``--home`` takes it (lat, lon, alt AMSL, heading)."""
    home = yaml.safe_load(world.read_text())["home"]
    return (float(home["lat_deg"]), float(home["lon_deg"]), float(home["alt_m"]), 0.0)


def errors_against_truth(report: dict[str, Any], truth: dict[str, Any]) -> list[dict[str, Any]]:
    """Each reported victim against the nearest transmitter of the truth file that no other
    victim took, in metres north, east and down of the truth at the reported latitude,
    longitude and altitude (nearest pairs first)."""
    victims = [v for v in report.get("victims", []) if v.get("lat_deg") is not None]
    pairs = []
    for v in victims:
        at = Geodetic(v["lat_deg"], v["lon_deg"], v["alt_m"])
        for t in truth["transmitters"]:
            d = ned_from_geodetic(Geodetic(t["lat_deg"], t["lon_deg"], t["alt_m"]), at)
            pairs.append((math.hypot(d[0], d[1]), v["id"], int(t["channel"]), d))
    taken_v: set[int] = set()
    taken_t: set[int] = set()
    out = []
    for _, vid, channel, d in sorted(pairs, key=lambda p: p[0]):
        if vid in taken_v or channel in taken_t:
            continue
        taken_v.add(vid)
        taken_t.add(channel)
        out.append(
            {
                "id": vid,
                "channel": channel,
                "error_ned_m": [round(c, 3) for c in d],
                "l1_m": round(sum(abs(c) for c in d), 3),
                "horizontal_m": round(math.hypot(d[0], d[1]), 3),
            }
        )
    return sorted(out, key=lambda e: e["id"])


def summary(
    report: dict[str, Any] | None, truth: dict[str, Any] | None, vehicle: str, wall_s: float
) -> dict[str, Any]:
    """What the table shows of one run: outcome, found/expected, mean L1 against the truth."""
    if report is None:
        return {"vehicle": vehicle, "outcome": "NO_REPORT", "wall_s": round(wall_s, 1)}
    errors = errors_against_truth(report, truth) if truth is not None else []
    l1 = [e["l1_m"] for e in errors if e.get("l1_m") is not None]
    return {
        "vehicle": vehicle,
        "outcome": report["outcome"],
        "found": report["found"],
        "expected": report["expected_victims"],
        "mission_time_s": report["mission_time_s"],
        "errors": errors,
        "mean_l1_m": round(sum(l1) / len(l1), 3) if l1 else None,
        "report_mean_l1_m": _companion_mean_l1(report, "error_m"),
        "own_position_mean_l1_m": _companion_mean_l1(report, "error_own_m"),
        "wall_s": round(wall_s, 1),
    }


def _companion_mean_l1(report: dict[str, Any], key: str) -> float | None:
    """The mean L1 of the companion's own evaluation in its report: ``error_m`` (its local
    frame against the truth's) or ``error_own_m`` (against the vehicle's own position)."""
    l1 = [v[key]["l1"] for v in report.get("victims", []) if v.get(key)]
    return round(sum(l1) / len(l1), 3) if l1 else None


def tlog_facts(path: pathlib.Path) -> dict[str, Any]:
    """What the flight's log shows of the companion's start on this vehicle: the largest step
    between two consecutive stamps, the most HOME_POSITION requests within one second of the
    vehicle's clock, and the companion's own complaints of lateness."""
    if not path.is_file():
        return {}
    stamps: list[float] = []
    home_requests: list[float] = []
    late: list[str] = []
    for item in read_tlog(path):
        stamps.append(item.timestamp_s)
        msg = item.msg
        if msg.get_srcComponent() != COMPANION_COMPID:
            continue
        if (
            msg.get_type() == "COMMAND_LONG"
            and msg.command == mavlink.MAV_CMD_REQUEST_MESSAGE
            and int(msg.param1) == mavlink.MAVLINK_MSG_ID_HOME_POSITION
        ):
            home_requests.append(item.timestamp_s)
        elif msg.get_type() == "STATUSTEXT" and "late" in msg.text:
            late.append(msg.text)
    steps = [b - a for a, b in itertools.pairwise(stamps)]
    busiest = max(
        (sum(1 for u in home_requests if t <= u < t + 1.0) for t in home_requests), default=0
    )
    return {
        "tlog_messages": len(stamps),
        "tlog_max_step_s": round(max(steps, default=0.0), 3),
        "tlog_backward_steps": sum(1 for d in steps if d < 0),
        "home_requests": len(home_requests),
        "home_requests_in_1_s": busiest,
        "late_texts": late,
    }


def _stop(proc: subprocess.Popen[bytes] | None, sig: int, wait_s: float) -> None:
    """Stop one process started here, by its id: ``sig``, then SIGKILL."""
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(wait_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _start(argv: list[str], log: pathlib.Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as f:
        return subprocess.Popen(argv, cwd=REPO, stdout=f, stderr=subprocess.STDOUT)


def fly(args: argparse.Namespace) -> dict[str, Any]:
    out: pathlib.Path = args.out_dir.resolve()
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    truth_path = out / "truth.json"
    serial = [f"udpclient:127.0.0.1:{p}" for p in (COMPANION_PORT, RECEIVER_PORT)]
    py = sys.executable
    receiver: subprocess.Popen[bytes] | None = None
    companion: subprocess.Popen[bytes] | None = None
    wall0 = time.monotonic()
    result: dict[str, Any] = {}
    copter = ArduCopter(serial, speedup=args.speedup, home=world_home(args.world))
    try:
        receiver = _start(
            [
                py,
                "-m",
                "sitl.receiver",
                "--vehicle",
                f"udpin:127.0.0.1:{RECEIVER_PORT}",
                "--world",
                str(args.world.resolve()),
                "--seed",
                str(args.seed),
                "--truth-out",
                str(truth_path),
            ],
            out / "receiver.log",
        )
        companion = _start(
            [
                py,
                "-m",
                "companion",
                "-v",
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{COMPANION_PORT}",
                "--search",
                str(args.search.resolve()),
                "--out-dir",
                str(out / "fly"),
                "--truth",
                str(truth_path),
            ],
            out / "companion.log",
        )
        try:
            rc = companion.wait(args.timeout)
        except subprocess.TimeoutExpired:
            # Too long: the companion is asked to stop (RTL, report INTERRUPTED).
            result["timed_out"] = True
            _stop(companion, signal.SIGINT, STOP_WAIT_S)
            rc = companion.returncode
        result["companion_rc"] = rc
        result["receiver_alive_at_end"] = receiver.poll() is None
        result["arducopter_alive_at_end"] = copter.proc.poll() is None
    finally:
        # A stop that arrived now would cut this cleanup short and leave ArduCopter running;
        # what follows it is bounded (reading files), so one arriving later is not needed.
        _ignore_stops()
        _stop(companion, signal.SIGINT, STOP_WAIT_S)
        _stop(receiver, signal.SIGINT, 10.0)
        with contextlib.suppress(OSError):
            shutil.copyfile(copter.log_path, out / "arducopter.log")
        copter.stop()
    wall = time.monotonic() - wall0
    report_path = out / "fly" / "report.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else None
    truth = json.loads(truth_path.read_text()) if truth_path.is_file() else None
    result.update(summary(report, truth, "ArduCopter 4.6.3", wall))
    result.update(tlog_facts(out / "fly" / "flight.tlog"))
    result["out_dir"] = str(out)
    return result


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--world", type=pathlib.Path, required=True)
    p.add_argument("--search", type=pathlib.Path, required=True)
    p.add_argument("--out-dir", type=pathlib.Path, required=True)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--speedup", type=float, default=5.0)
    p.add_argument("--timeout", type=float, default=1800.0, help="wall seconds for the flight")
    args = p.parse_args()
    os.environ.setdefault("MAVLINK20", "1")
    signal.signal(signal.SIGTERM, _raise_stopped)
    signal.signal(signal.SIGINT, _raise_stopped)
    try:
        print(json.dumps(fly(args)), flush=True)
    except StoppedError as why:
        print(f"fly_arducopter: stopped by {why}", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
