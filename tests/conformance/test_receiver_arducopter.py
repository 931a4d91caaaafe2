"""The ARVA receiver node attached to ArduPilot's real ArduCopter 4.6.3 SITL (issue 8).

ArduCopter's serial1 goes to ``python -m sitl.receiver``; a ground station on serial0 sees the
receiver only through ArduCopter's own MAVLink routing, as a companion would. The driver
(tests/conformance/drive_receiver.py) runs everything inside a loopback-only network namespace
and reports what it saw; this test asserts what a user would notice: readings arrive, stamped on
the vehicle's clock, their distance and flux axis those of the true geometry (on the ground and
while climbing), marking and unmarking answered, a wrong channel refused with its reason, a
receiver for another home refusing to attach in one line, a clean stop on Ctrl-C.
"""

import json
from typing import Any

import pytest

from tests.conformance import netns

SPEEDUP = 8.0
"""ArduCopter is known to fly well at 5-10x; the EKF takes GPS after ~41 s of sim time."""

WALL_LIMIT_S = 300.0
"""The whole drive takes about 8 s on an idle machine; a busy one only slows it."""

SKIP = netns.skip_reason()
pytestmark = pytest.mark.skipif(SKIP is not None, reason=str(SKIP))


@pytest.fixture(scope="module")
def seen() -> dict[str, Any]:
    proc = netns.run_in_netns(
        "tests.conformance.drive_receiver", ["--speedup", f"{SPEEDUP:g}"], timeout_s=WALL_LIMIT_S
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def _with_signal(readings: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in readings if r["channel"] == 1 and "expected_distance" in r]


def test_readings_reach_the_ground_station_through_arducopter(seen: dict[str, Any]) -> None:
    assert seen["node_heartbeats"] >= 1
    ground = _with_signal(seen["ground"])
    assert len(ground) >= 4
    assert all(r["n"] == 1 for r in ground)


def test_readings_are_stamped_on_the_vehicles_clock(seen: dict[str, Any]) -> None:
    readings = seen["ground"] + seen["after_mark"] + seen["after_unmark"] + seen["climb"]
    for r in readings:
        # In whole milliseconds: the time_boot_ms of ArduCopter's messages.
        assert r["us_rem_ms"] == 0, r
        # Never ahead of the vehicle's clock as the ground station knows it when the reading
        # arrives (its own 50 Hz streams may trail the receiver's link by a pass), and behind
        # it only by the node's latency (a busy machine's scheduling, times the speed-up).
        assert -0.1 <= r["clock"] - r["t"] <= 2.0, r
    for r in _with_signal(readings):
        # The stamp is the instant of one of the vehicle's own 50 Hz states.
        assert r["truth_dt"] <= 0.021, r
    first, last = readings[0], readings[-1]
    # The stamps advance with the vehicle's clock, not the wall's.
    ratio = (last["t"] - first["t"]) / (last["clock"] - first["clock"])
    assert 0.9 < ratio < 1.1, (first, last)


def test_readings_agree_with_the_geometry(seen: dict[str, Any]) -> None:
    ground = _with_signal(seen["ground"])
    climb = _with_signal(seen["climb"])
    assert max(r["height"] for r in climb) > 4.0, "the take-off was not seen"
    for r in ground + climb:
        # The ideal receiver: 5 % field noise (1.7 % in distance) about the noiseless reading
        # of the true field, and the flux axis along it.
        assert abs(r["distance"] / r["expected_distance"] - 1.0) < 0.08, r
        assert r["axis_error_deg"] < 3.0, r
    # Climbing away, the distance grows with the true range.
    assert climb[-1]["distance"] > ground[-1]["distance"] + 2.0


def test_mark_and_unmark_are_answered(seen: dict[str, Any]) -> None:
    assert seen["mark_ack"] == 0
    assert all(r["channel"] == -1 and r["distance"] == -1 for r in seen["after_mark"])
    assert all(r["n"] == 1 for r in seen["after_mark"])
    assert seen["bad_mark_ack"] == 2  # MAV_RESULT_DENIED
    assert seen["bad_mark_text"] == "ARVA: no transmitter on channel 9"
    assert seen["unmark_ack"] == 0
    assert [r["channel"] for r in seen["after_unmark"]] == [1, 1]


def test_a_receiver_for_another_home_refuses_in_one_line(seen: dict[str, Any]) -> None:
    assert seen["stranger_exited"] and seen["stranger_rc"] == 2
    errors = [line for line in seen["stranger_out"].splitlines() if "error" in line]
    assert len(errors) == 1
    assert "1002 m" in errors[0] and "from the world's home" in errors[0]
    assert "Traceback" not in seen["stranger_out"]


def test_ctrl_c_stops_the_node_cleanly(seen: dict[str, Any]) -> None:
    assert seen["node_rc"] == 0
    assert "pose from SIM_STATE (the simulator's true state)" in seen["node_out"]
    last = seen["node_out"].strip().splitlines()[-1]
    assert last.startswith("sitl.receiver: stopped at") and "pose from SIM_STATE" in last
    assert "Traceback" not in seen["node_out"]
    assert seen["arducopter_alive_at_end"]
