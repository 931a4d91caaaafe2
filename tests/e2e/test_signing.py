"""MAVLink 2 signing (``--sign-key``): a signed link works, anything unsigned or mis-signed is
dropped, and a whole mission flies signed."""

import hashlib
import json
import pathlib
import subprocess
import sys
import time

import pytest

from avalanche import signing
from tests.e2e.mavclient import REPO, GroundStation, ground_station, mavlink, sitl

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


@pytest.mark.parametrize("passphrase", [None, "the wrong passphrase"])
def test_unsigned_or_missigned_commands_are_dropped(
    tmp_path: pathlib.Path, key_file: pathlib.Path, passphrase: str | None
) -> None:
    gs = ground_station()
    if passphrase is None:
        # Unsigned: it cannot check the SITL's signatures either, so it hears everything.
        pass
    else:
        _signed(gs, passphrase)
        gs.conn.mav.signing.allow_unsigned_callback = None
    try:
        with sitl(
            tmp_path, [f"udpout:127.0.0.1:{gs.port}"], extra=("--sign-key", str(key_file))
        ) as proc:
            if passphrase is None:
                gs.vehicle_heartbeat()
            else:
                # Its messages fail the check here, but their datagrams say where it is.
                deadline = time.monotonic() + 30
                while not gs.conn.clients and time.monotonic() < deadline:
                    gs.pump(0.2)
            for _ in range(3):
                gs.conn.mav.command_long_send(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)
            if passphrase is None:
                gs.sim_wait(3.0)
                assert "COMMAND_ACK" not in gs.latest, "an unsigned command was answered"
            else:
                # A wrong key: the SITL's signatures fail here too; nothing is accepted.
                for _ in range(10):
                    gs.pump(0.2)
                assert "HEARTBEAT" not in gs.latest
            out = proc.stop()
    finally:
        gs.close()
    dropped = int(out.rsplit("), ", 1)[1].split()[0])
    assert dropped >= 3, out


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
            str(DATA / "small_search.yaml"),
            "--world",
            str(DATA / "small_world.yaml"),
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
