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
