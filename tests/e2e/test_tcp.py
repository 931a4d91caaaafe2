"""TCP links: the SITL listening (as ArduPilot's SITL on 5760) and the SITL connecting out."""

import os
import pathlib
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

from tests.e2e.mavclient import mavlink, sitl


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _connect(spec: str, timeout_s: float = 20.0) -> mavutil.mavfile:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return mavutil.mavlink_connection(
                spec, source_system=255, dialect="ardupilotmega", retries=0
            )
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)  # the SITL process is still starting: retry the connect


def _heartbeat_and_ack(conn: mavutil.mavfile) -> None:
    hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
    assert hb is not None and hb.type == mavlink.MAV_TYPE_QUADROTOR
    conn.mav.command_long_send(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=20)
    assert ack is not None and ack.command == 31337
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED


def test_a_tcp_client_flies_the_sitl_listening_on_tcpin(tmp_path: pathlib.Path) -> None:
    port = _free_port()
    with sitl(tmp_path, [f"tcpin:127.0.0.1:{port}"], speedup=5.0):
        conn = _connect(f"tcp:127.0.0.1:{port}")
        try:
            _heartbeat_and_ack(conn)
        finally:
            conn.close()


def test_the_sitl_connects_out_to_a_tcp_listener(tmp_path: pathlib.Path) -> None:
    port = _free_port()
    conn = mavutil.mavlink_connection(
        f"tcpin:127.0.0.1:{port}", source_system=255, dialect="ardupilotmega"
    )
    try:
        with sitl(tmp_path, [f"tcp:127.0.0.1:{port}"], speedup=5.0):
            _heartbeat_and_ack(conn)
    finally:
        conn.close()
