"""Who the SITL listens to: on a udpout link only its peer; and routing between its links."""

import pathlib
import socket

from tests.e2e.mavclient import ground_station, mavlink, sitl

UNSUPPORTED_COMMAND = 31337


def test_a_stranger_writing_to_the_sitls_socket_is_not_heard(tmp_path: pathlib.Path) -> None:
    """Any process on the host can send to the SITL's udpout socket: it is not the peer that
    link talks to, so its command is neither obeyed nor answered."""
    gs = ground_station()
    stranger_mav = mavlink.MAVLink(None, 255, 190)
    try:
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
            sitl(tmp_path, [f"udpout:127.0.0.1:{gs.port}"]) as proc,
        ):
            stranger.bind(("127.0.0.1", 0))
            stranger.setblocking(False)
            gs.vehicle_heartbeat()
            (sitl_addr,) = gs.conn.clients  # where the SITL's datagrams come from
            cmd = mavlink.MAVLink_command_long_message(
                1, 1, UNSUPPORTED_COMMAND, 0, 0, 0, 0, 0, 0, 0, 0
            )
            stranger.sendto(cmd.pack(stranger_mav), sitl_addr)
            gs.sim_wait(2.0)
            assert "COMMAND_ACK" not in gs.latest
            assert gs.command(UNSUPPORTED_COMMAND) == mavlink.MAV_RESULT_UNSUPPORTED  # the peer
            out = proc.stop()
            try:
                data = stranger.recv(65535)
            except BlockingIOError:
                data = b""
    finally:
        gs.close()
    assert data == b"", "the stranger was answered"
    assert "1 from other addresses ignored" in out, out


def test_a_ground_station_hears_the_companion_through_the_vehicle(tmp_path: pathlib.Path) -> None:
    """Two links: what the companion (1:191) broadcasts on one reaches the ground station on
    the other once the station has spoken there, as ArduPilot routes it."""
    companion, station = ground_station(), ground_station()
    companion.conn.mav.srcSystem, companion.conn.mav.srcComponent = 1, 191
    try:
        outs = [f"udpout:127.0.0.1:{companion.port}", f"udpout:127.0.0.1:{station.port}"]
        with sitl(tmp_path, outs):
            companion.vehicle_heartbeat()
            station.vehicle_heartbeat()
            station.heartbeat()  # the station is now known on link 1
            companion.heartbeat()
            companion.sim_wait(1.0)
            companion.conn.mav.statustext_send(mavlink.MAV_SEVERITY_INFO, b"VICTIM 1 routed")
            text = station.wait_statustext("VICTIM 1")
    finally:
        companion.close()
        station.close()
    assert text == "VICTIM 1 routed"
