"""Trust under real conditions, over real UDP between real processes, paced (issue 7).

A third MAVLink connection force-disarms the vehicle in the middle of a paced search; a user
presses Ctrl-C in ``companion fly``; a SIGTERM or a SIGKILL hits ``companion sim``. Each
must end with a named outcome and a non-zero exit, the vehicle disarmed, and no process left.
"""

import contextlib
import functools
import json
import math
import os
import pathlib
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from companion.tlog import read_tlog
from tests.e2e.mavclient import (
    REPO,
    GroundStation,
    companion,
    free_udp_port,
    ground_station,
    mavlink,
    processes_naming,
    sitl,
)

DATA = pathlib.Path(__file__).parent / "data"
SEARCH = DATA / "small_search.yaml"
WORLD = DATA / "small_world.yaml"
TINY_SEARCH, TINY_WORLD = DATA / "tiny_search.yaml", DATA / "tiny_world.yaml"
FORCE = 21196
"""ArduPilot's magic param2 of MAV_CMD_COMPONENT_ARM_DISARM: disarm even in flight."""


def _start(*args: str, out: pathlib.Path) -> subprocess.Popen[str]:
    out.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(
        [sys.executable, "-m", "companion", *args],
        cwd=REPO,
        stdout=(out / "stdout.txt").open("w"),
        stderr=(out / "stderr.txt").open("w"),
        text=True,
    )


def _finished(proc: subprocess.Popen[str], timeout_s: float) -> int:
    """The exit code of a companion left to end by itself; killed if it has not within
    ``timeout_s`` (the test then fails on the timeout, with nothing left running)."""
    try:
        return proc.wait(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _searching(gs: GroundStation, sim_s: float = 20.0, timeout_s: float = 300.0) -> None:
    """Wait (for messages) until the vehicle has flown the search for ``sim_s`` sim seconds."""
    started: list[float] = []

    def search_under_way(g: GroundStation) -> bool:
        if not g.armed or g.mode != 4 or g.local_ned()[2] > -8.0 or g.speed() < 1.0:
            return False
        started.append(g.sim_s)
        return g.sim_s - started[0] >= sim_s

    gs.until(search_under_way, timeout_s)


def _sitl_pids(marker: str) -> list[int]:
    """Live ``python -m sitl`` processes whose command line holds ``marker``."""
    return processes_naming(marker, "sitl")


def _report(out: pathlib.Path) -> dict[str, object]:
    data: dict[str, object] = json.loads((out / "report.json").read_text())
    return data


def test_a_force_disarm_mid_search_from_a_third_connection_is_a_named_fault(
    tmp_path: pathlib.Path,
) -> None:
    gs = ground_station()
    try:
        out = tmp_path / "run"
        proc = _start(
            "sim",
            "--speedup",
            "10",
            "--gcs",
            f"udpout:127.0.0.1:{gs.port}",
            "--search",
            str(SEARCH),
            "--world",
            str(WORLD),
            "--seed",
            "3",
            "--out-dir",
            str(out),
            out=tmp_path,
        )
        try:
            gs.vehicle_heartbeat(timeout_s=30.0)
            assert gs.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10) == 0
            _searching(gs)
            gs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE)
            code = proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    finally:
        gs.close()
    stderr = (tmp_path / "stderr.txt").read_text()
    assert "Traceback" not in stderr
    report = _report(out)
    assert (report["outcome"], report["fault"]) == ("ABORTED_FAILSAFE", "VEHICLE_DISARMED")
    assert code == 4
    # Coverage counts only what was flown before the disarm.
    assert 0.0 < float(report["coverage_fraction"]) < 1.0  # type: ignore[arg-type]
    assert report["holes"]


def test_ctrl_c_in_fly_returns_the_vehicle_disarms_it_and_reports_interrupted(
    tmp_path: pathlib.Path,
) -> None:
    gs = ground_station()
    port = free_udp_port()  # for the companion's udpin
    try:
        with sitl(
            tmp_path,
            [f"udpout:127.0.0.1:{port}", f"udpout:127.0.0.1:{gs.port}"],
            speedup=10.0,
            world=WORLD,
            extra=("--seed", "3"),
        ):
            out = tmp_path / "fly"
            proc = _start(
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--search",
                str(SEARCH),
                "--out-dir",
                str(out),
                out=tmp_path,
            )
            try:
                gs.vehicle_heartbeat(timeout_s=30.0)
                assert gs.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10) == 0
                _searching(gs)
                proc.send_signal(signal.SIGINT)
                gs.until(lambda g: g.mode == 6, 10.0)  # RTL
                code = proc.wait(timeout=180)
                # It waited for the vehicle to come home and disarm (read through what the
                # station's socket buffered meanwhile).
                gs.until(lambda g: not g.armed, 600.0)
                n, e, _ = gs.local_ned()
                assert abs(n) < 3.0 and abs(e) < 3.0
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    finally:
        gs.close()
    assert code == 130
    assert "Traceback" not in (tmp_path / "stderr.txt").read_text()
    report = _report(out)
    assert (report["outcome"], report["fault"]) == ("INTERRUPTED", "USER_STOP")


@contextlib.contextmanager
def _sim_under_way(tmp_path: pathlib.Path, out: pathlib.Path) -> Iterator[subprocess.Popen[str]]:
    """``companion sim --fast`` on the small world, once its tlog shows the flight going; killed
    on the way out if still running."""
    proc = _start(
        *("sim", "--fast", "--search", str(SEARCH), "--world", str(WORLD)),
        *("--out-dir", str(out)),
        out=tmp_path,
    )
    try:
        deadline = time.monotonic() + 60.0
        while not (out / "flight.tlog").exists() or (out / "flight.tlog").stat().st_size < 50_000:
            assert time.monotonic() < deadline, "the mission never got going"
            time.sleep(0.05)
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_no_sitl_outlives_companion_sim(tmp_path: pathlib.Path, sig: signal.Signals) -> None:
    out = tmp_path / f"run-{sig.name}"
    marker = str(out / "sitl")
    with _sim_under_way(tmp_path, out) as proc:
        assert _sitl_pids(marker), "the SITL should be running"
        os.kill(proc.pid, sig)
        code = proc.wait(timeout=120)
    deadline = time.monotonic() + 10.0
    while _sitl_pids(marker) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _sitl_pids(marker) == []
    if sig is signal.SIGTERM:
        assert code == 130
        assert _report(out)["outcome"] == "INTERRUPTED"


def _importing(pid: int) -> bool:
    """Whether process ``pid`` has loaded numpy (Linux: its maps), so is past the first lines of
    its main module (which import nothing heavy) and into its imports."""
    try:
        return "_multiarray_umath" in pathlib.Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.skipif(not pathlib.Path("/proc/self/maps").exists(), reason="needs Linux's /proc")
@pytest.mark.parametrize("after_s", [0.0, 0.4, 1.4])
def test_a_sigterm_in_start_up_ends_as_a_ctrl_c_would(
    tmp_path: pathlib.Path, after_s: float
) -> None:
    """During the imports, the checks or the SITL's start: exit 130 and one line, as Ctrl-C
    gives (it had died of the signal: 143 in a shell, no word), and no SITL left behind."""
    out = tmp_path / "run"
    proc = _start(
        *("sim", "--fast", "--search", str(TINY_SEARCH), "--world", str(TINY_WORLD)),
        *("--out-dir", str(out)),
        out=tmp_path,
    )
    # From its imports on: before them, the interpreter itself is starting.
    deadline = time.monotonic() + 30.0
    while not _importing(proc.pid):
        assert proc.poll() is None and time.monotonic() < deadline, "no import under way"
        time.sleep(0.002)
    time.sleep(after_s)
    os.kill(proc.pid, signal.SIGTERM)
    code = _finished(proc, 120.0)
    err = (tmp_path / "stderr.txt").read_text()
    assert code == 130, err
    assert "Traceback" not in err and "internal error" not in err
    assert "interrupted" in err or "INTERRUPTED" in (tmp_path / "stdout.txt").read_text()
    deadline = time.monotonic() + 10.0
    while _sitl_pids(str(out)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _sitl_pids(str(out)) == []


def _files_up_to(size: int) -> None:
    """In the child: no file written beyond ``size`` bytes (EFBIG, as a full disk's ENOSPC)."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # an error from write(), not a kill


def test_outputs_that_cannot_be_written_are_named_and_the_exit_is_not_zero(
    tmp_path: pathlib.Path,
) -> None:
    """Files limited to 32 kB: the tlog stops early and the flight goes on; report.json is
    written; mission.png cannot be. The plot's OSError had been a traceback, exit 0."""
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "companion", "sim", "--fast", "--search", str(TINY_SEARCH)),
            *("--world", str(TINY_WORLD), "--out-dir", str(out)),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        preexec_fn=functools.partial(_files_up_to, 32_000),
    )
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    assert f"cannot write {out / 'mission.png'}: File too large" in proc.stderr
    assert "flight.tlog cannot be written" in proc.stderr
    assert _report(out)["outcome"] == "ALL_FOUND"  # what the flight did, whole
    assert not (out / "mission.png").exists()
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary left


def test_a_sitl_killed_mid_search_is_said_to_have_been_killed(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "run"
    with _sim_under_way(tmp_path, out) as proc:
        (pid,) = _sitl_pids(str(out / "sitl"))
        os.kill(pid, signal.SIGKILL)
        code = proc.wait(timeout=120)
    assert code not in (0, 130)
    said = (tmp_path / "stdout.txt").read_text() + (tmp_path / "stderr.txt").read_text()
    # Not the SITL's start-up line, which its log ends with: what happened to it.
    assert "the SITL was killed (SIGKILL)" in said, said[-2000:]
    assert _report(out)["outcome"] != "ALL_FOUND"


def test_a_report_nobody_reads_keeps_the_missions_exit_code(tmp_path: pathlib.Path) -> None:
    # `companion sim ... | head -0`: stdout closes before the report is printed. The flight
    # and its outputs are whole; only the printing fails, and it says so in one line.
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "companion", "sim", "--fast", "--search", str(TINY_SEARCH)),
            *("--world", str(TINY_WORLD), "--out-dir", str(out)),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    proc.stdout.close()
    _, err = proc.communicate(timeout=300)
    assert _report(out)["outcome"] == "ALL_FOUND"
    assert proc.returncode == 0, err
    assert f"cannot print to stdout (Broken pipe); the report is in {out}" in err
    assert "Traceback" not in err and "internal error" not in err


def _victims_saved(run_dir: pathlib.Path) -> int:
    try:
        state = json.loads((run_dir / "mission_state.json").read_text())
    except (OSError, ValueError):
        return 0
    return len(state["victims"])


def test_a_search_resumed_after_a_sigkill_finds_every_victim_exactly_once(
    tmp_path: pathlib.Path,
) -> None:
    port = free_udp_port()  # for the companion's udpin
    out = tmp_path / "fly"
    with sitl(
        tmp_path, [f"udpout:127.0.0.1:{port}"], speedup=10.0, world=WORLD, extra=("--seed", "3")
    ) as vehicle:
        fly = ["fly", "--connect", f"udpin:127.0.0.1:{port}", "--search", str(SEARCH)]
        first = _start(*fly, "--out-dir", str(out), out=tmp_path / "first")
        try:
            deadline = time.monotonic() + 240.0
            while _victims_saved(out) < 1:
                assert first.poll() is None, "the first companion ended before a victim"
                assert time.monotonic() < deadline, "no victim found by the first companion"
                time.sleep(0.05)
            first.kill()  # SIGKILL: no goodbye, the vehicle flies on in GUIDED
            first.wait()
        finally:
            if first.poll() is None:
                first.kill()
                first.wait()
        second = _start(
            *fly,
            "--resume",
            str(out),
            "--truth",
            str(vehicle.log_dir / "truth.json"),
            out=tmp_path / "second",
        )
        code = _finished(second, 300.0)
    stderr = (tmp_path / "second" / "stderr.txt").read_text()
    assert code == 0, stderr
    report = _report(out)
    assert report["outcome"] == "ALL_FOUND"
    victims = report["victims"]
    assert isinstance(victims, list) and len(victims) == 2
    truths = {tuple(v["truth_ned_m"]) for v in victims}
    assert len(truths) == 2, "a victim found twice"
    assert all(v["error_m"]["horizontal"] < 3.0 for v in victims)  # realistic GNSS: 0.8 m
    # No second take-off: the resumed companion never sent an arm or a take-off.
    assert (out / "flight-resume-1.tlog").is_file()
    sent = [
        m.msg.command
        for m in read_tlog(out / "flight-resume-1.tlog")
        if m.msg.get_type() == "COMMAND_LONG" and m.msg.get_srcComponent() == 191
    ]
    assert mavlink.MAV_CMD_NAV_TAKEOFF not in sent
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in sent
    # Both logs name the one search (the take-over's as resumed), as its saved state does.
    named = {
        name: [
            m.msg.text
            for m in read_tlog(out / name)
            if m.msg.get_type() == "STATUSTEXT" and m.msg.text.startswith("SEARCH ")
        ]
        for name in ("flight.tlog", "flight-resume-1.tlog")
    }
    search_id = json.loads((out / "mission_state.json").read_text())["search_id"]
    assert named == {
        "flight.tlog": [f"SEARCH {search_id}"],
        "flight-resume-1.tlog": [f"SEARCH {search_id} RESUMED"],
    }
    # The take-over's log rebuilds the whole search, with the victim found before it from the
    # first log beside it (alone, it holds that victim's announcement but not its readings).
    rebuilt = companion(
        *("report", str(out / "flight-resume-1.tlog"), "--search", str(SEARCH)),
        *("--out-dir", str(tmp_path / "rebuilt")),
        timeout=120,
    )
    assert rebuilt.returncode == 0, rebuilt.stderr
    # The killed companion's log has no end: expected of a take-over, not "cut short".
    assert "cut short" not in rebuilt.stderr and "missing" not in rebuilt.stderr.replace(
        "of the vehicle's messages are missing", ""
    )
    assert "from its logs: flight.tlog, flight-resume-1.tlog" in rebuilt.stdout
    again = _report(tmp_path / "rebuilt")
    assert again["outcome"] == "ALL_FOUND"
    assert isinstance(again["victims"], list) and len(again["victims"]) == 2
    for own, other in zip(victims, again["victims"], strict=True):
        assert math.dist(own["estimate_ned_m"], other["estimate_ned_m"]) < 0.05
        assert abs(own["time_found_s"] - other["time_found_s"]) < 1.0
    # Beside another search's log (one that ended ALL_FOUND), the take-over's log is refused,
    # not rebuilt with that search's victims as its own.
    other = tmp_path / "other"
    sim = companion(
        *("sim", "--fast", "--search", str(TINY_SEARCH), "--world", str(TINY_WORLD)),
        *("--out-dir", str(other)),
    )
    assert sim.returncode == 0, sim.stderr
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    shutil.copy(other / "flight.tlog", foreign / "flight.tlog")
    shutil.copy(out / "flight-resume-1.tlog", foreign / "flight-resume-1.tlog")
    mixed = companion(
        *("report", str(foreign / "flight-resume-1.tlog"), "--search", str(SEARCH)),
        *("--out-dir", str(tmp_path / "mixed")),
        timeout=120,
    )
    assert mixed.returncode == 2, mixed.stdout + mixed.stderr
    assert f"flight-resume-1.tlog cannot continue flight.tlog: it is search {search_id}'s" in (
        mixed.stderr
    )


def test_a_second_search_after_a_landing_hears_the_victims_the_first_marked(
    tmp_path: pathlib.Path,
) -> None:
    # The receiver stays powered between flights and keeps its marks: a new search that did not
    # clear them ignored every victim found before and ended AREA_COVERED, 0 of 1, exit 0.
    port = free_udp_port()
    with sitl(tmp_path, [f"udpout:127.0.0.1:{port}"], speedup=10.0, world=TINY_WORLD):
        for k in (1, 2):
            fly = ["fly", "--connect", f"udpin:127.0.0.1:{port}", "--search", str(TINY_SEARCH)]
            out = tmp_path / f"flight-{k}"
            code = _finished(_start(*fly, "--out-dir", str(out), out=tmp_path / f"log-{k}"), 300.0)
            report = _report(out)
            assert (code, report["outcome"]) == (0, "ALL_FOUND"), f"flight {k}: {report}"
            assert isinstance(report["victims"], list) and len(report["victims"]) == 1


def test_ctrl_c_at_a_terminal_reaches_both_programs_and_the_vehicle_still_comes_home(
    tmp_path: pathlib.Path,
) -> None:
    # A terminal's Ctrl-C goes to the whole foreground process group: the companion and the
    # SITL it started. The SITL must fly on until the companion has brought the vehicle home.
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "companion", "sim", "--fast", "--search", str(SEARCH)),
            *("--world", str(WORLD), "--out-dir", str(out)),
        ],
        cwd=REPO,
        stdout=(tmp_path / "stdout.txt").open("w"),
        stderr=(tmp_path / "stderr.txt").open("w"),
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    try:
        deadline = time.monotonic() + 60.0
        while not (out / "flight.tlog").exists() or (out / "flight.tlog").stat().st_size < 50_000:
            assert time.monotonic() < deadline, "the mission never got going"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    said = (tmp_path / "stdout.txt").read_text() + (tmp_path / "stderr.txt").read_text()
    assert code == 130, said[-2000:]
    report = _report(out)
    assert (report["outcome"], report["fault"]) == ("INTERRUPTED", "USER_STOP"), said[-2000:]
    # Home and disarmed, as the vehicle itself said in its last messages.
    tlog = read_tlog(out / "flight.tlog")
    last = {m.msg.get_type(): m.msg for m in tlog if m.msg.get_srcComponent() == 1}
    assert not last["HEARTBEAT"].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    pos = last["LOCAL_POSITION_NED"]
    assert abs(pos.x) < 3.0 and abs(pos.y) < 3.0 and pos.z > -1.0
    assert _sitl_pids(str(out / "sitl")) == []
