"""A paced SITL keeps its pace whoever talks to it: input never brings a frame forward."""

import pathlib
import time

from tests.e2e.mavclient import ground_station, mavlink, sitl


def test_a_peer_that_talks_all_the_time_does_not_run_the_simulation_ahead(
    tmp_path: pathlib.Path,
) -> None:
    """A station sending a message every half millisecond of wall time to a SITL paced at
    2x: the simulation may fall behind on a busy machine, never run ahead (reading input used
    to end a frame's wait: this ran 80 s of simulation in 3 s, a flood ran 1x at 29x)."""
    gs = ground_station()
    enc = mavlink.MAVLink(None, 255, 190)
    frame = bytes(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1).pack(enc))
    try:
        with sitl(tmp_path, [f"udpout:127.0.0.1:{gs.port}"], speedup=2.0):
            gs.vehicle_heartbeat()
            (sitl_addr,) = gs.conn.clients
            wall0, sim0 = time.monotonic(), gs.sim_s
            while time.monotonic() - wall0 < 3.0:
                for _ in range(10):
                    gs.conn.port.sendto(frame, sitl_addr)
                    time.sleep(0.0005)  # one datagram every half millisecond
                while gs.pump(0.0005) is not None:  # and read all the vehicle said
                    pass
            wall, sim = time.monotonic() - wall0, gs.sim_s - sim0
    finally:
        gs.close()
    assert sim > 1.0  # it did run
    assert sim <= 2.0 * wall * 1.15 + 0.1, f"{sim:.2f} s simulated in {wall:.2f} s at 2x"


def test_a_lockstep_sitl_gives_up_on_a_silent_companion_after_its_patience(
    tmp_path: pathlib.Path,
) -> None:
    """A companion that answers a few frames, then falls silent: the SITL waits
    ``--lockstep-patience`` wall seconds, then exits with one line. (`companion sim --fast`
    passes 600 s: a machine busy enough to starve a live companion for 30 s had ended one
    run of a 200-world campaign that way, a seed that flies through on an idle one.)"""
    gs = ground_station()
    answered = 0
    try:
        with sitl(
            tmp_path,
            [f"udpout:127.0.0.1:{gs.port}"],
            extra=["--lockstep", "--lockstep-patience", "2"],
        ) as proc:
            deadline = time.monotonic() + 20.0
            while answered < 10 and time.monotonic() < deadline:
                m = gs.pump(0.1)
                if m is not None and m.get_type() == "TIMESYNC" and m.tc1 == 0:
                    gs.conn.mav.timesync_send(m.ts1 + 1, m.ts1)
                    answered += 1
            silent_since = time.monotonic()
            assert proc.proc.wait(15.0) != 0
            waited = time.monotonic() - silent_since
            out = proc.stop()
    finally:
        gs.close()
    assert answered == 10
    assert 1.5 < waited < 8.0
    assert "lockstep: no TIMESYNC answer for 2 s" in out
