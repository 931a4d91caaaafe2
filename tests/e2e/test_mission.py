"""Whole missions over real UDP between real processes (issue 4).

The small world (tests/e2e/data) keeps each mission to a few seconds of wall time in lockstep;
the full-size acceptance (seeds 1..10 on the default avalanche) is measured with the same
command and reported in the README.
"""

import ast
import json
import math
import os
import pathlib
import pty
import re
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from avalanche import Geodetic
from companion.config import load_search_config
from companion.tlog import TlogWriter, read_tlog
from tests.e2e.mavclient import REPO, free_udp_port, mavlink, sitl
from tests.e2e.mavclient import companion as _companion

DATA = pathlib.Path(__file__).parent / "data"
SEARCH = DATA / "small_search.yaml"
WORLD = DATA / "small_world.yaml"
TINY_SEARCH, TINY_WORLD = DATA / "tiny_search.yaml", DATA / "tiny_world.yaml"
OUTPUTS = ("report.json", "flight.tlog", "victims.geojson", "victims.kml", "mission.png")


def _sim(out: pathlib.Path, seed: int) -> subprocess.CompletedProcess[str]:
    return _companion(
        "sim",
        "--fast",
        "--seed",
        str(seed),
        "--search",
        str(SEARCH),
        "--world",
        str(WORLD),
        "--out-dir",
        str(out),
    )


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("mission") / "seed3"
    res = _sim(out, 3)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    assert "leaked" not in res.stderr  # extension objects freed at exit (nanobind says so if not)
    return out


def test_fast_sim_finds_every_victim_and_writes_every_output(fast_run: pathlib.Path) -> None:
    for name in OUTPUTS:
        assert (fast_run / name).stat().st_size > 0, name
    report = json.loads((fast_run / "report.json").read_text())
    assert set(report) == {
        "seed",
        "outcome",
        "expected_victims",
        "found",
        "mission_time_s",
        "path_length_m",
        "coverage_fraction",
        "fault",
        "holes",
        "victims",
        "uncertainty",
    }
    assert report["fault"] is None
    assert report["seed"] == 3
    assert report["outcome"] == "ALL_FOUND"
    assert report["found"] == report["expected_victims"] == 2
    assert 0.0 < report["coverage_fraction"] <= 1.0
    assert report["mission_time_s"] > 60.0
    for v in report["victims"]:
        assert set(v) == {
            "id",
            "estimate_ned_m",
            "lat_deg",
            "lon_deg",
            "alt_m",
            "uncertainty_m",
            "sigma_ned_m",
            "time_found_s",
            "truth_ned_m",
            "error_m",
            "error_own_m",
        }
        # The realistic world: the GNSS wanders 0.8 m per axis (1 σ), so the estimate is off by
        # about that much, which the method cannot see; never by more than a probe line's reach.
        assert v["error_m"]["l1"] < 5.0
        assert v["error_m"]["horizontal"] < 3.0
        assert 0.0 < v["uncertainty_m"] < 5.0
    mean_l1 = sum(v["error_m"]["l1"] for v in report["victims"]) / len(report["victims"])
    assert mean_l1 < 4.0


def test_in_the_ideal_world_the_method_alone_beats_the_papers_error(
    tmp_path: pathlib.Path,
) -> None:
    """With the estimate the truth (``realism: ideal``) what is left is the localisation's own
    error: far below the paper's survey mean of 0.653 m (L1)."""
    world = tmp_path / "ideal.yaml"
    world.write_text("realism: ideal\n" + WORLD.read_text())
    out = tmp_path / "ideal"
    res = _companion(
        "sim",
        "--fast",
        "--seed",
        "3",
        "--search",
        str(SEARCH),
        "--world",
        str(world),
        "--out-dir",
        str(out),
    )
    assert res.returncode == 0, res.stdout + res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["outcome"] == "ALL_FOUND"
    errors = [v["error_m"]["l1"] for v in report["victims"]]
    assert sum(errors) / len(errors) < 0.2 and max(errors) < 0.653


def test_the_same_seed_gives_a_byte_identical_report(
    fast_run: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    again = tmp_path / "again"
    res = _sim(again, 3)
    assert res.returncode == 0, res.stderr
    assert (again / "report.json").read_bytes() == (fast_run / "report.json").read_bytes()


def _setpoints(tlog: pathlib.Path) -> np.ndarray:
    """(t, pos, vel, acc) of every SET_POSITION_TARGET_LOCAL_NED the companion sent."""
    rows = []
    for item in read_tlog(tlog):
        m = item.msg
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.get_srcComponent() == 191:
            rows.append(
                [m.time_boot_ms / 1e3, m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz]
            )
    return np.array(rows)


def test_the_commanded_stream_respects_every_limit(fast_run: pathlib.Path) -> None:
    limits = load_search_config(SEARCH).limits
    period = load_search_config(SEARCH).setpoint_period_s
    sp = _setpoints(fast_run / "flight.tlog")
    assert len(sp) > 1000
    dt = np.diff(sp[:, 0])
    assert np.allclose(dt, period, atol=1e-3), "one setpoint per control period, none skipped"
    tol = 1e-3
    vel, acc = sp[:, 4:7], sp[:, 7:10]
    assert np.max(np.hypot(vel[:, 0], vel[:, 1])) <= limits.speed_m_s + tol
    assert np.max(-vel[:, 2]) <= limits.climb_m_s + tol
    assert np.max(vel[:, 2]) <= limits.descent_m_s + tol
    assert np.max(np.hypot(acc[:, 0], acc[:, 1])) <= limits.accel_m_s2 + tol
    assert np.max(np.abs(acc[:, 2])) <= limits.vertical_accel_m_s2 + tol
    jerk = np.diff(acc, axis=0) / period
    assert np.max(np.hypot(jerk[:, 0], jerk[:, 1])) <= limits.jerk_m_s3 * (1 + 1e-3) + tol
    assert np.max(np.abs(jerk[:, 2])) <= limits.vertical_jerk_m_s3 * (1 + 1e-3) + tol
    # Never a jump: each position follows from the last within what the speed allows.
    step = np.linalg.norm(np.diff(sp[:, 1:4], axis=0), axis=1)
    assert np.max(step) <= math.hypot(limits.speed_m_s, limits.climb_m_s) * period + 0.01


def test_the_tlog_holds_the_parameters_and_replays_in_flight_time(fast_run: pathlib.Path) -> None:
    names = set()
    stamps = []
    boot = []
    for item in read_tlog(fast_run / "flight.tlog"):
        m = item.msg
        if m.get_type() == "PARAM_VALUE":
            names.add(m.param_id)
        if m.get_type() == "ATTITUDE":
            stamps.append(item.timestamp_s)
            boot.append(m.time_boot_ms / 1e3)
    assert {"WPNAV_SPEED", "GUID_TIMEOUT", "SYSID_THISMAV"} <= names
    # Stamps are start time + vehicle time: a lockstep run logs the pace the vehicle flew.
    assert stamps[-1] - stamps[0] == pytest.approx(boot[-1] - boot[0], abs=0.05)


def test_companion_never_imports_the_simulator() -> None:
    for path in (REPO / "companion").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] != "sitl", f"{path.name} imports {name}"
    code = (
        "import sys, pkgutil, importlib, companion\n"
        "for m in pkgutil.walk_packages(companion.__path__, 'companion.'):\n"
        "    importlib.import_module(m.name)\n"
        "print(sorted(n for n in sys.modules if n.split('.')[0] == 'sitl'))\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert res.stdout.strip() == "[]"


FLIGHT_AUDIT = r"""
import json, pathlib, subprocess, sys, time
opened = []
def hook(event, args):
    if event == "open" and isinstance(args[0], (str, pathlib.Path)):
        opened.append(str(args[0]))
sys.addaudithook(hook)
from avalanche import Geodetic
from companion.config import load_search_config
from companion.runner import run_mission
from companion.tlog import TlogWriter
from companion.vehicle import VehicleLink
out = pathlib.Path(sys.argv[1])
config = load_search_config(pathlib.Path(sys.argv[2]))
tlog = TlogWriter(out / "flight.tlog", start_unix_us=0)
link = VehicleLink("udpin:127.0.0.1:0", tlog=tlog)
port = link.conn.port.getsockname()[1]
proc = subprocess.Popen(
    [sys.executable, "-m", "sitl", "--lockstep", "--lockstep-rate", "25", "--world", sys.argv[3],
     "--seed", "3", "--out", f"udpout:127.0.0.1:{port}", "--log-dir", str(out / "sitl")],
    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
before = len(opened)
mission = run_mission(config, link, lockstep=True)
flight_opened = opened[before:]
proc.terminate(); proc.wait(10); link.close(); tlog.close()
print(json.dumps({"outcome": mission.outcome.value, "opened": flight_opened}))
"""


def test_the_mission_reads_no_ground_truth(tmp_path: pathlib.Path) -> None:
    """During the flight the companion opens no file at all: it knows only its config and
    MAVLink. (The truth is read afterwards, by the evaluation step, in simulations only.)"""
    script = tmp_path / "audit.py"
    script.write_text(FLIGHT_AUDIT)
    res = subprocess.run(
        [sys.executable, str(script), str(tmp_path), str(TINY_SEARCH), str(TINY_WORLD)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    result = json.loads(res.stdout.strip().splitlines()[-1])
    assert result["outcome"] == "ALL_FOUND"
    assert not [p for p in result["opened"] if "truth" in p or p.endswith((".yaml", ".json"))]


def test_fly_against_a_separately_started_sitl_at_speedup_10(tmp_path: pathlib.Path) -> None:
    """``python -m sitl`` alone plus ``python -m companion fly --connect udpin:...`` at 10×.

    The tiny world (one victim, 93 s of flight): paced, a mission's wall time is its flight's
    over the speed-up, and more on a busy machine, where the small world's took 68 s."""
    port = free_udp_port()  # for the companion's udpin
    with sitl(
        tmp_path,
        [f"udpout:127.0.0.1:{port}"],
        speedup=10.0,
        world=TINY_WORLD,
        extra=("--seed", "3"),
    ) as proc:
        res = _companion(
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--search",
            str(TINY_SEARCH),
            "--out-dir",
            str(tmp_path / "fly"),
            "--truth",
            str(proc.log_dir / "truth.json"),
            timeout=300,
        )
    assert res.returncode == 0, res.stdout + res.stderr
    report = json.loads((tmp_path / "fly" / "report.json").read_text())
    assert report["outcome"] == "ALL_FOUND"
    assert report["found"] == 1
    assert all(v["error_m"]["horizontal"] < 3.0 for v in report["victims"])  # GNSS 0.8 m
    for name in OUTPUTS:
        assert (tmp_path / "fly" / name).exists(), name


def test_a_mission_against_no_vehicle_fails_cleanly(tmp_path: pathlib.Path) -> None:
    """No heartbeat at all: one line, exit code 1, and the (empty) report is still written."""
    port = free_udp_port()  # for the companion's udpin
    res = _companion(
        "fly",
        "--connect",
        f"udpin:127.0.0.1:{port}",
        "--search",
        str(SEARCH),
        "--out-dir",
        str(tmp_path / "none"),
        "--wait",
        "2",
        timeout=120,
    )
    assert res.returncode != 0
    assert "Traceback" not in res.stderr
    report = json.loads((tmp_path / "none" / "report.json").read_text())
    assert report["outcome"] == "ERROR"
    _ = mavlink  # the dialect the companion speaks is the one the test station speaks


def test_the_report_is_rebuilt_from_the_tlog_alone(
    fast_run: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    """``companion report FLIGHT.tlog``: the same victims, from the log's readings and marks."""
    out = tmp_path / "rebuilt"
    res = _companion(
        "report",
        str(fast_run / "flight.tlog"),
        "--search",
        str(SEARCH),
        "--truth",
        str(fast_run / "sitl" / "truth.json"),
        "--out-dir",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    live = json.loads((fast_run / "report.json").read_text())
    rebuilt = json.loads((out / "report.json").read_text())
    assert rebuilt["outcome"] == live["outcome"]
    assert rebuilt["found"] == live["found"]
    assert rebuilt["mission_time_s"] == pytest.approx(live["mission_time_s"], abs=0.2)
    assert rebuilt["path_length_m"] == pytest.approx(live["path_length_m"], rel=0.01)
    assert rebuilt["coverage_fraction"] == pytest.approx(live["coverage_fraction"], abs=0.02)
    for a, b in zip(live["victims"], rebuilt["victims"], strict=True):
        assert a["estimate_ned_m"] == b["estimate_ned_m"]
        assert a["error_m"] == b["error_m"]
        assert a["error_own_m"] is not None and a["error_own_m"] == b["error_own_m"]
        assert a["time_found_s"] == pytest.approx(b["time_found_s"], abs=0.1)
    for name in ("victims.geojson", "victims.kml", "mission.png"):
        assert (out / name).stat().st_size > 0


def test_report_refuses_a_log_that_is_not_a_flight(tmp_path: pathlib.Path) -> None:
    bogus = tmp_path / "notes.tlog"
    bogus.write_text("not a telemetry log\n")
    for args in ((str(bogus),), (str(tmp_path / "missing.tlog"),)):
        res = _companion("report", *args)
        assert res.returncode == 2, res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr


@pytest.mark.parametrize(("name", "victims"), [("slope", 4), ("steep", 1)])
def test_on_a_slope_every_victim_is_found_and_the_floor_is_kept(
    tmp_path: pathlib.Path, name: str, victims: int
) -> None:
    """An 18° avalanche: the pattern follows the terrain plane, approaches never fly closer to
    it than offset_to_plane (eq. 9-10), and an upright transmitter beside a line — whose flux
    runs near vertically into the snow — is reached by flying to the dipole fit. A 30° one:
    the approach, flown up the slope, stops its descent at the floor in time (it sank to
    0.74 m above the snow, TOO_LOW, when the gap to the floor was closed linearly)."""
    search, world = DATA / f"{name}_search.yaml", DATA / f"{name}_world.yaml"
    out = tmp_path / name
    res = _companion(
        "sim",
        "--fast",
        "--seed",
        "1",
        "--search",
        str(search),
        "--world",
        str(world),
        "--out-dir",
        str(out),
    )
    assert res.returncode == 0, res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["outcome"] == "ALL_FOUND" and report["found"] == victims
    assert all(v["error_m"]["l1"] < 5.0 for v in report["victims"])  # realistic GNSS
    config = load_search_config(search)
    truth = json.loads((out / "sitl" / "truth.json").read_text())
    home_alt = truth["home"]["alt_m"]
    _, terrain = config.area.resolve(Geodetic(0.0, 0.0, home_alt))
    offset = config.approach.offset_to_plane_m
    lowest = math.inf
    airborne = False
    for item in read_tlog(out / "flight.tlog"):
        m = item.msg
        if m.get_type() == "EXTENDED_SYS_STATE":
            airborne = m.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
        if m.get_type() == "LOCAL_POSITION_NED" and airborne:
            lowest = min(lowest, terrain.down_m(m.x, m.y, home_alt) - m.z)
    assert lowest >= offset - 0.3, f"flew {lowest:.2f} m above the terrain plane"


def test_report_says_when_a_log_is_not_the_flight_it_claims(
    fast_run: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    """No success rebuilt that the log does not hold: another config, two flights in one log,
    a log cut short."""
    tlog = (fast_run / "flight.tlog").read_bytes()
    other = _companion(
        "report", str(fast_run / "flight.tlog"), "--search", str(DATA / "tiny_search.yaml"),
        "--out-dir", str(tmp_path / "other"),
    )  # fmt: skip
    assert other.returncode == 2, other.stderr
    assert "the search config says 1: give the config it was flown with" in other.stderr
    twice = tmp_path / "twice.tlog"
    twice.write_bytes(tlog + tlog)
    res = _companion("report", str(twice), "--search", str(SEARCH))
    assert res.returncode == 2 and "2 flights in one log" in res.stderr, res.stderr
    cut = tmp_path / "cut" / "flight.tlog"
    cut.parent.mkdir()
    cut.write_bytes(tlog[: len(tlog) // 2])
    res = _companion("report", str(cut), "--search", str(SEARCH))
    assert res.returncode == 1, res.stderr
    assert json.loads((cut.parent / "rebuilt" / "report.json").read_text())["outcome"] == "ERROR"
    assert "ends before the flight said how it ended" in res.stderr
    # Its start cut off instead (a victim's readings and mark with it): what is left is rebuilt,
    # as no success. Before, a log that held fewer victims than it announced was refused.
    headless = tmp_path / "headless" / "flight.tlog"
    headless.parent.mkdir()
    headless.write_bytes(tlog[len(tlog) // 2 :])
    res = _companion("report", str(headless), "--search", str(SEARCH))
    assert res.returncode == 1, res.stderr
    rebuilt = json.loads((headless.parent / "rebuilt" / "report.json").read_text())
    assert rebuilt["outcome"] == "ERROR"
    assert "part of it is missing" in res.stderr


def test_a_resume_that_never_hears_the_vehicle_reports_the_search_so_far(
    fast_run: pathlib.Path, tmp_path: pathlib.Path
) -> None:
    """The vehicle is gone when the search is resumed: the report is still the search's, with
    what the earlier flight flew (its time, its coverage, its picture), not 0 s and 0 %."""
    run = tmp_path / "run"
    shutil.copytree(fast_run, run)
    before = json.loads((run / "report.json").read_text())
    # As if the first companion had been killed before it said how the search ended: a search
    # that can be resumed (its log without the end's announcement, its report not complete).
    (run / "report.json").write_text(json.dumps({**before, "outcome": "INTERRUPTED"}))
    kept = [
        m
        for m in read_tlog(fast_run / "flight.tlog")
        if not (m.msg.get_type() == "STATUSTEXT" and m.msg.text.startswith("MISSION "))
    ]
    log = TlogWriter(run / "flight.tlog", start_unix_us=0)
    for m in kept:
        log.write(round(m.timestamp_s * 1e6), bytes(m.msg.get_msgbuf()))
    log.close()
    (run / "mission.png").write_bytes(b"the earlier picture")
    res = _companion(
        "fly", "--resume", str(run), "--search", str(SEARCH),
        "--connect", "udpin:127.0.0.1:0", "--wait", "1",
    )  # fmt: skip
    assert res.returncode == 1, res.stderr
    after = json.loads((run / "report.json").read_text())
    assert after["outcome"] == "ERROR" and after["fault"] == "LINK_LOST"
    assert len(after["victims"]) == len(before["victims"])
    assert after["mission_time_s"] == pytest.approx(before["mission_time_s"], abs=5.0)
    assert after["coverage_fraction"] == pytest.approx(before["coverage_fraction"], abs=0.02)
    assert after["path_length_m"] == pytest.approx(before["path_length_m"], rel=0.01)
    assert (run / "mission.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_relative_paths_are_the_users_from_wherever_sim_is_run(tmp_path: pathlib.Path) -> None:
    """A team's own configs/world.yaml, given relative from its own folder: the SITL (which
    runs in the repository) flew the repository's configs/world.yaml instead (4 transmitters,
    where the team's has 1), wrote its truth into the repository, and the report claimed
    ALL_FOUND 2 of 2 for a world of 1."""
    configs = tmp_path / "configs"
    configs.mkdir()
    shutil.copy(DATA / "tiny_world.yaml", configs / "world.yaml")
    shutil.copy(DATA / "tiny_search.yaml", configs / "search.yaml")
    res = _companion(
        *("sim", "--fast", "--world", "configs/world.yaml", "--search", "configs/search.yaml"),
        *("--out-dir", "out"),
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["outcome"] == "ALL_FOUND" and report["expected_victims"] == 1
    truth = json.loads((tmp_path / "out" / "sitl" / "truth.json").read_text())
    assert len(truth["transmitters"]) == 1
    assert all(v["truth_ned_m"] is not None for v in report["victims"])


def test_a_transmitter_passed_close_after_approaches_that_failed_far_is_approached(
    tmp_path: pathlib.Path,
) -> None:
    """Seed 127 of the small world, as a 300-run campaign found it: channel 1 was approached
    twice from 47 m (the coarse signal came and went, the approaches were abandoned) and once
    more before the receiver turned the approach to channel 2. With three approaches used the
    vehicle then passed it at 13 m, heard it all the way in, and flew on: AREA_COVERED, one of
    two found. Heard much closer than any approach came, it is approached again."""
    res = _sim(tmp_path / "seed127", 127)
    assert res.returncode == 0, res.stdout + res.stderr
    report = json.loads((tmp_path / "seed127" / "report.json").read_text())
    assert report["outcome"] == "ALL_FOUND"
    assert sorted(v["truth_ned_m"] is not None for v in report["victims"]) == [True, True]
    assert all(v["error_m"]["horizontal"] < 3.0 for v in report["victims"])


def test_the_bars_last_line_on_a_terminal_gives_the_reports_coverage(
    tmp_path: pathlib.Path,
) -> None:
    """On a terminal the bar's coverage is measured every 30 s of flight in the background; its
    last line is the report's figure. A search stopped with Ctrl-C had shown 36 % covered
    where the report said 37 %: the flight since the last measurement, and the way home."""
    out = tmp_path / "run"
    master, slave = pty.openpty()
    cmd = ["sim", "--fast", "--seed", "2", "--search", str(SEARCH), "--world", str(WORLD)]
    printed = tmp_path / "stdout.txt"
    with printed.open("wb") as stdout:
        proc = subprocess.Popen(
            [sys.executable, "-m", "companion", *cmd, "--out-dir", str(out)],
            cwd=REPO,
            stdin=subprocess.DEVNULL,
            stdout=stdout,
            stderr=slave,
        )
    os.close(slave)
    shown = bytearray()
    stopped = False
    try:
        while chunk := _read(master):
            shown += chunk
            if not stopped and re.search(rb"search +\S+ +[1-9]\d*% covered", shown):
                proc.send_signal(signal.SIGINT)  # once the bar has shown some coverage
                stopped = True
        assert proc.wait(timeout=300) == 130
    finally:
        os.close(master)
        proc.kill()
        proc.wait()
    bars = [line for line in shown.decode(errors="replace").split("\r") if "% covered" in line]
    figure = re.search(r"coverage (\d+) %", printed.read_text())  # the printed report's
    assert figure is not None, printed.read_text()
    assert f"{int(figure[1]):3d}% covered" in bars[-1], bars[-3:]
    assert "done" in bars[-1]


def _read(fd: int) -> bytes:
    try:
        return os.read(fd, 65536)
    except OSError:  # EIO: the child's end of the terminal closed
        return b""
