"""A whole search by ``companion fly`` on ArduPilot's real ArduCopter 4.6.3 SITL (issue 8).

ArduCopter's serial0 goes to the companion, serial1 to the ARVA receiver node
(``python -m sitl.receiver``); the driver (tests/conformance/fly_arducopter.py) runs everything
inside a loopback-only network namespace and judges the report against the receiver's truth.
Two transmitters on 140 m x 90 m (tests/e2e/data/small_world.yaml): about a minute of wall time
at 5x on an idle machine. The default avalanche flies behind ``make arducopter-mission``.

Not part of ``make test``: ArduCopter's SITL runs free at its ``--speedup`` against the wall
clock (no lockstep), so on a busy machine the companion's 10 Hz control and the receiver's 50 Hz
poses fall behind the vehicle, and a minute of two cores is taken from the rest of the suite.
Set ``ARDUCOPTER_MISSION=1`` to run it (``make arducopter-mission`` flies both worlds).
"""

import json
import os
import pathlib
import signal
import subprocess
import time
from typing import Any

import pytest

from tests.conformance import netns

SPEEDUP = 5.0
FLIGHT_TIMEOUT_S = 600.0
"""The flight takes about 60 s of wall time on an idle machine; a busy one only slows it."""
PAPERS_MEAN_L1_M = 0.653
"""The survey's mean L1 error: the bound a whole mission must beat (measured here: 0.10 m)."""

SKIP = netns.skip_reason()
if SKIP is None and os.environ.get("ARDUCOPTER_MISSION") != "1":
    SKIP = (
        "a whole search on ArduCopter SITL is timing-sensitive (free-running at 5x, about a "
        "minute of both cores): set ARDUCOPTER_MISSION=1, or run make arducopter-mission"
    )
pytestmark = [
    pytest.mark.skipif(SKIP is not None, reason=str(SKIP)),
    pytest.mark.xdist_group("conformance"),
]
DATA = netns.REPO / "tests" / "e2e" / "data"


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("arducopter-mission") / "small"
    proc = netns.run_in_netns(
        "tests.conformance.fly_arducopter", _args(out), timeout_s=FLIGHT_TIMEOUT_S + 120.0
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def _args(out: pathlib.Path) -> list[str]:
    args = ["--world", str(DATA / "small_world.yaml"), "--search", str(DATA / "small_search.yaml")]
    args += ["--seed", "1", "--speedup", f"{SPEEDUP:g}", "--timeout", f"{FLIGHT_TIMEOUT_S:g}"]
    return [*args, "--out-dir", str(out)]


def test_the_small_world_ends_all_found_on_arducopter(flown: dict[str, Any]) -> None:
    assert flown["outcome"] == "ALL_FOUND", flown
    assert flown["companion_rc"] == 0
    assert (flown["found"], flown["expected"]) == (2, 2)
    assert not flown.get("timed_out")
    assert len(flown["errors"]) == 2
    assert flown["mean_l1_m"] < PAPERS_MEAN_L1_M, flown["errors"]


def test_the_log_runs_on_the_vehicles_clock_from_its_start(flown: dict[str, Any]) -> None:
    """ArduCopter sends nothing timed until asked for a stream: the log must neither start
    at 0 s and jump to the vehicle's uptime, nor fire a burst of HOME_POSITION requests."""
    assert flown["tlog_messages"] > 1000
    assert flown["tlog_backward_steps"] == 0
    assert flown["tlog_max_step_s"] < 5.0
    assert flown["home_requests_in_1_s"] <= 2


def test_the_receiver_and_the_vehicle_lived_to_the_end(flown: dict[str, Any]) -> None:
    assert flown["receiver_alive_at_end"] and flown["arducopter_alive_at_end"]


def _running_in_group(pgid: int) -> list[str]:
    """The command lines of the processes of group ``pgid`` still running (zombies, which
    init has yet to reap, do not run)."""
    running = []
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
            cmdline = stat.with_name("cmdline").read_bytes()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2 :].split()
        if int(fields[2]) == pgid and fields[0] != "Z":
            running.append(cmdline.replace(b"\0", b" ").decode(errors="replace"))
    return running


def test_a_stop_in_flight_stops_everything_it_started(tmp_path: pathlib.Path) -> None:
    """SIGTERM (what run_in_netns sends on Ctrl-C) while the companion flies: the driver stops
    the companion (which reports INTERRUPTED), the receiver and ArduCopter by itself, within
    the grace run_in_netns gives it, and nothing of its process group is left."""
    out = tmp_path / "stopped"
    proc = netns.popen_in_netns("tests.conformance.fly_arducopter", _args(out))
    try:
        tlog = out / "fly" / "flight.tlog"
        deadline = time.monotonic() + 300.0
        while not (tlog.is_file() and tlog.stat().st_size > 200_000):
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "the companion never got going"
            time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=netns.STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the driver took longer than {netns.STOP_GRACE_S:g} s to stop")
        assert proc.returncode == 130, err[-3000:]
        assert "stopped by SIGTERM" in err
        left = _running_in_group(proc.pid)
        assert not left, f"still running after the driver stopped: {left}"
        report = json.loads((out / "fly" / "report.json").read_text())
        assert report["outcome"] == "INTERRUPTED"
    finally:
        netns.kill(proc)
