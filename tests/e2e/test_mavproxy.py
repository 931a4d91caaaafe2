"""MAVProxy, a real ground station, connects to the SITL and flies it from its command line.

MAVProxy runs headless: its commands come through stdin (a pipe: it reads it as its console),
its output goes to a file that the test reads. It listens on ``udpin:127.0.0.1:0`` (a free
port the kernel picks, read back from the process's sockets: no guessed port), the SITL sends
to it and to this test's own pymavlink listener. HOME and the working directory are the
test's tmp_path, where MAVProxy leaves its mav.tlog and mav.parm.
"""

import json
import math
import os
import pathlib
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack

import psutil  # type: ignore[import-untyped]
import pytest

from companion import child
from sitl.autopilot.params import PARAMS
from tests.e2e.mavclient import REPO, GroundStation, ground_station, sitl

DATA = pathlib.Path(__file__).parent / "data"

MAVPROXY = shutil.which("mavproxy.py", path=str(pathlib.Path(sys.executable).parent))


class MavProxy:
    """A MAVProxy process driven through its stdin, its output read from a file."""

    def __init__(self, home: pathlib.Path, extra: tuple[str, ...] = ()) -> None:
        assert MAVPROXY is not None
        self.output = home / "mavproxy.out"
        env = dict(os.environ, HOME=str(home), PYTHONUNBUFFERED="1")
        env.pop("DISPLAY", None)  # no GUI modules
        with self.output.open("wb") as out:
            self.proc = subprocess.Popen(
                [MAVPROXY, "--master", "udpin:127.0.0.1:0", "--source-system", "255", *extra],
                cwd=home,
                env=env,
                stdin=subprocess.PIPE,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        self.seen = 0
        """How much of the output ``expect`` has consumed."""

    def port(self, timeout_s: float = 60.0) -> int:
        """The UDP port MAVProxy's master link is bound to (once it has bound it)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, self.text()
            ports = [
                c.laddr.port
                for c in psutil.Process(self.proc.pid).net_connections(kind="udp4")
                if c.laddr and c.laddr.ip == "127.0.0.1"
            ]
            if len(ports) == 1:
                return int(ports[0])
            time.sleep(0.05)  # waiting for MAVProxy's start-up, not for the simulation
        raise TimeoutError(f"MAVProxy bound no UDP port within {timeout_s} s:\n{self.text()}")

    def text(self) -> str:
        return self.output.read_text(errors="replace")

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line.encode() + b"\n")
        self.proc.stdin.flush()

    def expect(
        self, pattern: str, timeout_s: float = 60.0, anywhere: bool = False
    ) -> re.Match[str]:
        """The next match of ``pattern`` in MAVProxy's output after the previous one.

        ``anywhere``: in all of the output so far, for lines that come in no fixed order.
        """
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        while True:
            text = self.text()
            m = regex.search(text, 0 if anywhere else self.seen)
            if m is not None:
                self.seen = max(self.seen, m.end())
                return m
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise AssertionError(
                    f"MAVProxy never printed {pattern!r}; its output:\n{text[-4000:]}"
                )
            time.sleep(0.05)  # polling a file MAVProxy writes, not the simulation

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.stdin.close()  # type: ignore[union-attr]
                self.proc.wait(15)
            except (OSError, subprocess.TimeoutExpired):
                child.stop(self.proc)


@pytest.fixture
def mavproxy(tmp_path: pathlib.Path) -> Iterator[tuple[MavProxy, GroundStation, pathlib.Path]]:
    if MAVPROXY is None:
        pytest.fail("mavproxy.py is not installed next to this Python (pip install MAVProxy)")
    with ExitStack() as stack:
        mp = MavProxy(tmp_path)
        stack.callback(mp.stop)
        listener = ground_station()
        stack.callback(listener.close)
        outs = [f"udpout:127.0.0.1:{mp.port()}", f"udpout:127.0.0.1:{listener.port}"]
        stack.enter_context(sitl(tmp_path / "sitl-run", outs, speedup=5.0))
        yield mp, listener, tmp_path


def test_mavproxy_connects_loads_parameters_and_flies(mavproxy) -> None:
    mp, listener, home = mavproxy
    # It recognises the vehicle and shows its mode by name.
    mp.expect(r"Detected vehicle 1:1 on link 0", anywhere=True)
    mp.expect(r"STABILIZE> Mode STABILIZE", anywhere=True)
    # It loads every parameter (MAVFTP is refused, so through the parameter protocol).
    m = mp.expect(r"Received (\d+) parameters", anywhere=True)
    assert int(m.group(1)) == len(PARAMS)
    mp.expect(r"GPS lock at 2(59[5-9]|60[0-5]) meters", anywhere=True)  # home 2600 m, v_acc 1.5
    mp.send("param show SYSID_THISMAV")
    mp.expect(r"SYSID_THISMAV\s+1(\.0)?\b")
    mp.send("param show WPNAV_SPEED")
    mp.expect(r"WPNAV_SPEED\s+1000(\.0)?\b")
    # Mode, arm, take off: as a pilot would type them.
    mp.send("mode GUIDED")
    mp.expect(r"DO_SET_MODE: ACCEPTED")
    mp.expect(r"GUIDED>")
    mp.send("arm throttle")
    mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED")
    mp.expect(r"ARMED")
    mp.send("takeoff 10")
    mp.expect(r"NAV_TAKEOFF: ACCEPTED")
    # The vehicle climbs to 10 m (seen by our own listener on the SITL's second link).
    listener.wait_type("LOCAL_POSITION_NED")
    listener.until(lambda g: abs(-g.local_ned()[2] - 10.0) < 0.5, 30.0)
    listener.sim_wait(2.0)
    assert abs(-listener.local_ned()[2] - 10.0) < 0.5
    hb = listener.vehicle_heartbeat()
    assert hb.custom_mode == 4 and listener.armed
    # And lands when told to.
    mp.send("mode LAND")
    mp.expect(r"LAND>")
    listener.until(lambda g: not g.armed, 60.0)
    mp.expect(r"DISARMED")
    text = mp.text()
    assert "fence breach" not in text  # no fence here: nothing to breach
    assert "Traceback" not in text
    # MAVProxy's files are where we asked.
    assert (home / "mav.tlog").stat().st_size > 0
    parm = (home / "mav.parm").read_text()
    assert re.search(r"^SYSID_THISMAV\s+1", parm, re.MULTILINE)


MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.4210000\t10.9850000\t2600.0\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t10.0\t1
2\t0\t3\t16\t0\t0\t0\t0\t47.4212695\t10.9850000\t10.0\t1
3\t0\t3\t16\t0\t0\t0\t0\t47.4212695\t10.9853980\t15.0\t1
4\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""
"""A take-off to 10 m, a waypoint 30 m north, one 30 m east of it at 15 m, RTL."""


def test_a_mission_loaded_in_mavproxy_is_flown_in_auto_and_lands_at_home(mavproxy) -> None:
    mp, listener, home = mavproxy
    (home / "mission.txt").write_text(MISSION)
    mp.expect(r"GPS lock at 2(59[5-9]|60[0-5]) meters", anywhere=True)  # home 2600 m, v_acc 1.5
    mp.send(f"wp load {home / 'mission.txt'}")
    mp.expect(r"Sent all 5 waypoints|Loaded 5 waypoints", anywhere=True)
    mp.send("mode GUIDED")
    mp.expect(r"GUIDED>")
    mp.send("arm throttle")
    mp.expect(r"ARMED")
    mp.send("mode AUTO")
    mp.expect(r"AUTO>")
    listener.wait_type("LOCAL_POSITION_NED")
    # Over both waypoints (seen by our own listener), then home and disarmed.
    for n, e, d in ((30.0, 0.0, -10.0), (30.0, 30.0, -15.0)):
        listener.until(lambda g, p=(n, e, d): math.dist(g.local_ned(), p) < 2.5, 90.0)
    listener.until(lambda g: not g.armed, 120.0)
    assert math.hypot(*listener.local_ned()[:2]) < 1.5
    mp.expect(r"DISARMED")
    text = mp.text()
    # MAVProxy announces each MISSION_CURRENT: every item in turn, RTL last.
    shown = [int(m) for m in re.findall(r"^waypoint (\d+)$", text, re.MULTILINE)]
    assert shown == [1, 2, 3, 4], text[-3000:]
    assert "Traceback" not in text


def test_the_companions_victim_messages_show_in_mavproxy(tmp_path: pathlib.Path) -> None:
    """MAVProxy on the SITL's ground-station port, the companion on its own: the SITL routes
    the companion's STATUSTEXTs (system 1, component 191) to MAVProxy, as ArduPilot does.

    MAVProxy shows the STATUSTEXTs of its target component only, the autopilot's unless told
    to take every component of the vehicle (``--target-system 1 --target-component 0``)."""
    if MAVPROXY is None:
        pytest.fail("mavproxy.py is not installed next to this Python (pip install MAVProxy)")
    mp = MavProxy(tmp_path, ("--target-system", "1", "--target-component", "0"))
    try:
        gcs = f"udpout:127.0.0.1:{mp.port()}"
        res = subprocess.run(
            [
                *(sys.executable, "-m", "companion", "sim", "--speedup", "10", "--seed", "1"),
                *("--gcs", gcs, "--out-dir", str(tmp_path / "run")),
                *("--search", str(DATA / "tiny_search.yaml")),
                *("--world", str(DATA / "tiny_world.yaml")),
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
            check=False,
        )
        assert res.returncode == 0, res.stderr
        m = mp.expect(r"VICTIM 1 (\d+\.\d+) (\d+\.\d+) \+-", timeout_s=30.0, anywhere=True)
    finally:
        mp.stop()
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    (victim,) = report["victims"]
    assert float(m.group(1)) == pytest.approx(victim["lat_deg"], abs=1e-6)
    assert float(m.group(2)) == pytest.approx(victim["lon_deg"], abs=1e-6)
