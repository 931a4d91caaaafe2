"""Who listens to whom: a SITL udpout link only to its peer, the companion only to the
vehicle's address; and routing between the SITL's links."""

import pathlib
import socket

import psutil  # type: ignore[import-untyped]

from tests.e2e.mavclient import free_udp_port, ground_station, mavlink, sitl
from tests.e2e.test_faults import DATA, _report, _searching, _start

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


def _udp_ports(pid: int) -> list[int]:
    return [
        c.laddr.port
        for c in psutil.Process(pid).net_connections(kind="udp4")
        if c.laddr and c.laddr.ip == "127.0.0.1"
    ]


def test_a_spoofed_heartbeat_from_another_process_neither_aborts_nor_hears_the_mission(
    tmp_path: pathlib.Path,
) -> None:
    """Mid-search, another process on the host sends the companion's port HEARTBEATs with the
    vehicle's ids saying RTL, armed: the companion ignores them (they come from an address
    that is not the vehicle's), finishes the search, and sends that process nothing."""
    gs = ground_station()
    spoof = mavlink.MAVLink(None, 1, 1)
    armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    rtl = mavlink.MAVLink_heartbeat_message(2, 3, armed, 6, 4, 3)
    out = tmp_path / "run"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
        intruder.bind(("127.0.0.1", 0))
        intruder.setblocking(False)
        proc = _start(
            *("sim", "--speedup", "10", "--gcs", f"udpout:127.0.0.1:{gs.port}", "--seed", "3"),
            *("--search", str(DATA / "tiny_search.yaml"), "--world", str(DATA / "tiny_world.yaml")),
            *("--out-dir", str(out)),
            out=tmp_path,
        )
        try:
            gs.vehicle_heartbeat(timeout_s=30.0)
            _searching(gs, sim_s=5.0)
            (port,) = _udp_ports(proc.pid)
            for _ in range(20):
                intruder.sendto(rtl.pack(spoof), ("127.0.0.1", port))
                gs.sim_wait(0.2)
            code = proc.wait(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            gs.close()
        try:
            heard = intruder.recv(65535)
        except BlockingIOError:
            heard = b""
    report = _report(out)
    assert (report["outcome"], code) == ("ALL_FOUND", 0), (tmp_path / "stderr.txt").read_text()
    assert heard == b"", "the intruder was sent the mission's traffic"


def test_a_vehicle_of_another_system_is_named_when_it_is_not_the_one_expected(
    tmp_path: pathlib.Path,
) -> None:
    """A SITL with SYSID_THISMAV 2: fly waits for system 1, then says it heard system 2."""
    port = free_udp_port()  # for the companion's udpin
    out = tmp_path / "fly"
    with sitl(tmp_path, [f"udpout:127.0.0.1:{port}"], extra=("--sysid", "2")):
        proc = _start(
            *("fly", "--connect", f"udpin:127.0.0.1:{port}", "--wait", "3"),
            *("--out-dir", str(out)),
            out=tmp_path,
        )
        code = proc.wait(timeout=120)
    stderr = (tmp_path / "stderr.txt").read_text()
    assert code != 0
    assert "(system 1 expected; heard system 2)" in stderr, stderr


def test_fly_speaks_first_to_a_vehicle_that_waits_to_be_spoken_to(tmp_path: pathlib.Path) -> None:
    """``--connect udpout:`` to a vehicle on a udpin endpoint (a radio, a router): it sends
    nothing until someone has spoken to it, so the companion says hello first, as a ground
    station does."""
    port = free_udp_port()  # the SITL's udpin
    out = tmp_path / "fly"
    tiny = ("--search", str(DATA / "tiny_search.yaml"))
    with sitl(tmp_path, [f"udpin:127.0.0.1:{port}"], world=DATA / "tiny_world.yaml"):
        proc = _start(
            *("fly", "--connect", f"udpout:127.0.0.1:{port}", "--wait", "20", *tiny),
            *("--out-dir", str(out)),
            out=tmp_path,
        )
        code = proc.wait(timeout=300)
    assert code == 0, (tmp_path / "stderr.txt").read_text()[-2000:]
    assert _report(out)["outcome"] == "ALL_FOUND"
