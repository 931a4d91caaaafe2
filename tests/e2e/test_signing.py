"""MAVLink 2 signing (``--sign-key``): a signed link works, anything unsigned or mis-signed is
dropped, and a whole mission flies signed."""

import hashlib
import json
import pathlib
import socket
import subprocess
import sys
from collections.abc import Callable

import pytest

from avalanche import signing
from tests.e2e.mavclient import REPO, GroundStation, free_udp_port, ground_station, mavlink, sitl

PASSPHRASE = "avalanche rescue 2026"
DATA = pathlib.Path(__file__).parent / "data"


@pytest.fixture
def key_file(tmp_path: pathlib.Path) -> pathlib.Path:
    path = tmp_path / "signing.key"
    path.write_text(PASSPHRASE + "\n")
    return path


def _signed(gs: GroundStation, passphrase: str) -> None:
    gs.conn.setup_signing(
        hashlib.sha256(passphrase.encode()).digest(),
        sign_outgoing=True,
        initial_timestamp=signing.initial_timestamp(),
        link_id=0,
    )


def test_a_station_with_the_key_hears_signed_messages_and_is_answered(
    tmp_path: pathlib.Path, key_file: pathlib.Path
) -> None:
    gs = ground_station()
    _signed(gs, PASSPHRASE)
    try:
        with sitl(tmp_path, [f"udpout:127.0.0.1:{gs.port}"], extra=("--sign-key", str(key_file))):
            hb = gs.vehicle_heartbeat()
            assert hb._signed, "the SITL signs what it sends"
            assert gs.command(31337) == mavlink.MAV_RESULT_UNSUPPORTED
            gs.wait_gps_fix()
            assert gs.set_mode(4) == mavlink.MAV_RESULT_ACCEPTED
    finally:
        gs.close()


def _dropped(out: str) -> int:
    """The SITL's exit line: '... N bad datagrams dropped'."""
    return int(out.rsplit("), ", 1)[1].split(maxsplit=1)[0])


def test_unsigned_commands_are_dropped(tmp_path: pathlib.Path, key_file: pathlib.Path) -> None:
    gs = ground_station()  # no key: it hears the SITL (unchecked) but cannot sign
    try:
        with sitl(
            tmp_path, [f"udpout:127.0.0.1:{gs.port}"], extra=("--sign-key", str(key_file))
        ) as proc:
            gs.vehicle_heartbeat()
            for _ in range(3):
                gs.conn.mav.command_long_send(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)
            gs.sim_wait(3.0)
            assert "COMMAND_ACK" not in gs.latest, "an unsigned command was answered"
            out = proc.stop()
    finally:
        gs.close()
    assert _dropped(out) >= 3, out


def test_commands_signed_with_another_key_are_dropped(
    tmp_path: pathlib.Path, key_file: pathlib.Path
) -> None:
    """A raw socket plays the station: it counts the SITL's datagrams to know that time has
    passed there (their signatures cannot be checked with the wrong key)."""
    wrong = mavlink.MAVLink(None, 255, 190)
    wrong.signing.secret_key = hashlib.sha256(b"the wrong passphrase").digest()
    wrong.signing.sign_outgoing = True
    wrong.signing.timestamp = signing.initial_timestamp()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(30.0)
        port = sock.getsockname()[1]
        with sitl(
            tmp_path, [f"udpout:127.0.0.1:{port}"], extra=("--sign-key", str(key_file))
        ) as proc:
            _, sitl_addr = sock.recvfrom(65535)
            for _ in range(3):
                sock.sendto(
                    mavlink.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0).pack(
                        wrong
                    ),
                    sitl_addr,
                )
            # Frames keep coming: 100 of them (about 2 s of simulation at 50 frames a second
            # with a batch each) mean the SITL has read our datagrams long since.
            for _ in range(100):
                sock.recvfrom(65535)
            out = proc.stop()
    assert _dropped(out) >= 3, out


def test_an_unsigned_arm_is_ignored_and_a_signed_one_obeyed(
    tmp_path: pathlib.Path, key_file: pathlib.Path
) -> None:
    gs = ground_station()
    _signed(gs, PASSPHRASE)
    unsigned = mavlink.MAVLink(None, 255, 190)  # the same ids, no key
    arm = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    try:
        with sitl(tmp_path, [f"udpout:127.0.0.1:{gs.port}"], extra=("--sign-key", str(key_file))):
            gs.vehicle_heartbeat()
            gs.wait_gps_fix()
            assert gs.set_mode(4) == mavlink.MAV_RESULT_ACCEPTED
            gs.conn.write(arm.pack(unsigned))
            gs.sim_wait(3.0)
            assert not gs.armed, "an unsigned arm was obeyed"
            assert "COMMAND_ACK" not in gs.latest or gs.latest["COMMAND_ACK"].command != 400
            assert gs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            gs.until(lambda g: g.armed, 5.0)
    finally:
        gs.close()


UNSUPPORTED_COMMAND = 31337


def _count(seen: list[int]) -> Callable[[GroundStation, mavlink.MAVLink_message], None]:
    def note(_: GroundStation, msg: mavlink.MAVLink_message) -> None:
        if msg.get_type() == "COMMAND_ACK" and msg.command == UNSUPPORTED_COMMAND:
            seen.append(msg.result)

    return note


def _drain(station: GroundStation, seen: list[int]) -> None:
    """Count the answers among what ``station`` has received and not yet read."""
    while (msg := station.pump(0.0)) is not None:
        _count(seen)(station, msg)


def _command_frame(gs: GroundStation) -> bytes:
    cmd = mavlink.MAVLink_command_long_message(1, 1, UNSUPPORTED_COMMAND, 0, 0, 0, 0, 0, 0, 0, 0)
    return bytes(cmd.pack(gs.conn.mav))


def test_a_signed_frame_replayed_to_the_other_link_is_refused(
    tmp_path: pathlib.Path, key_file: pathlib.Path
) -> None:
    """Station A's signed command is answered; the same bytes sent again on the SITL's other
    link are not (pymavlink alone keeps one replay table per link, and takes them as new)."""
    a, b = ground_station(), ground_station()
    _signed(a, PASSPHRASE)
    acks_a: list[int] = []
    acks_b: list[int] = []
    try:
        outs = [f"udpout:127.0.0.1:{a.port}", f"udpout:127.0.0.1:{b.port}"]
        with sitl(tmp_path, outs, extra=("--sign-key", str(key_file))) as proc:
            a.vehicle_heartbeat()
            b.vehicle_heartbeat()
            frame = _command_frame(a)
            a.conn.write(frame)
            ack = a.wait_type("COMMAND_ACK", lambda m: m.command == UNSUPPORTED_COMMAND)
            assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
            b.sim_wait(1.0, _count(acks_b))
            _drain(a, acks_a)
            before = (len(acks_a), len(acks_b))
            b.conn.write(frame)  # the captured frame, replayed to link 1
            b.sim_wait(3.0, _count(acks_b))
            _drain(a, acks_a)
            out = proc.stop()
    finally:
        a.close()
        b.close()
    assert (len(acks_a), len(acks_b)) == before, "the replayed command was answered"
    assert _dropped(out) >= 1, out


def test_a_forged_far_future_frame_locks_no_one_out(
    tmp_path: pathlib.Path, key_file: pathlib.Path
) -> None:
    """A frame with station A's stream id, a timestamp of 2^48 - 10 and a wrong signature:
    pymavlink alone records the timestamp before it checks the signature, and every later
    frame of A would be refused as old."""
    gs = ground_station()
    _signed(gs, PASSPHRASE)
    try:
        with sitl(tmp_path, [f"udpout:127.0.0.1:{gs.port}"], extra=("--sign-key", str(key_file))):
            gs.vehicle_heartbeat()
            forged = bytearray(_command_frame(gs))
            forged[-12:-6] = (2**48 - 10).to_bytes(6, "little")
            forged[-6:] = bytes(6)
            gs.conn.write(bytes(forged))
            gs.sim_wait(1.0)
            assert gs.command(UNSUPPORTED_COMMAND) == mavlink.MAV_RESULT_UNSUPPORTED
    finally:
        gs.close()


@pytest.mark.parametrize("content", [None, "", "\n"])
def test_a_bad_key_file_is_a_one_line_error(tmp_path: pathlib.Path, content: str | None) -> None:
    path = tmp_path / "key"
    if content is not None:
        path.write_text(content)
    for program in ("sitl", "companion"):
        args = ["--sign-key", str(path)]
        if program == "companion":
            args = ["sim", *args]
        res = subprocess.run(
            [sys.executable, "-m", program, *args],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "--sign-key" in lines[0] and "Traceback" not in res.stderr


def test_a_whole_mission_flies_signed(tmp_path: pathlib.Path, key_file: pathlib.Path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "sim",
            "--sign-key",
            str(key_file),
            "--seed",
            "3",
            "--search",
            str(DATA / "tiny_search.yaml"),
            "--world",
            str(DATA / "tiny_world.yaml"),
            "--out-dir",
            str(tmp_path / "run"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["outcome"] == "ALL_FOUND"
    assert "signed" in (tmp_path / "run" / "sitl" / "sitl.log").read_text()


@pytest.mark.parametrize(
    ("companion_key", "says"),
    [
        ("another passphrase", "messages refused for their signature: the same key on both"),
        (None, "the vehicle signs its messages and may obey only signed ones: --sign-key"),
    ],
    ids=["another key", "no key"],
)
def test_a_signing_mismatch_is_named_not_taken_for_silence(
    tmp_path: pathlib.Path, key_file: pathlib.Path, companion_key: str | None, says: str
) -> None:
    port = free_udp_port()
    args = ["fly", "--connect", f"udpin:127.0.0.1:{port}", "--wait", "5"]
    args += ["--search", str(DATA / "tiny_search.yaml"), "--out-dir", str(tmp_path / "fly")]
    if companion_key is not None:
        theirs = tmp_path / "other.key"
        theirs.write_text(companion_key + "\n")
        args += ["--sign-key", str(theirs)]
    with sitl(tmp_path, [f"udpout:127.0.0.1:{port}"], extra=("--sign-key", str(key_file))):
        proc = subprocess.run(
            [sys.executable, "-m", "companion", *args],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=180,
            check=False,
        )
    assert proc.returncode not in (0, 2), proc.stderr
    assert says in proc.stderr, proc.stderr[-2000:]
