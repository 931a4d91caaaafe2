"""``python -m companion`` through the real command line: bad input is one clear line, exit 2.

Every refusal must name the flag or the field and the reason on exactly one line of stderr,
without a traceback, and leave nothing behind (no run folder, no empty log).
"""

import io
import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.__main__ import TerminalProgress
from companion.config import load_search_config
from companion.resume import STATE_FILE, MissionState, config_digest
from companion.tlog import TlogWriter

REPO = pathlib.Path(__file__).resolve().parents[2]
AREA = "area:\n  corners_ne_m: [[20.0, -150.0], [20.0, 150.0], [170.0, 150.0], [170.0, -150.0]]\n"
FILES = {
    "bad-key.yaml": AREA + "sensor:\n  rnage_m: 50.0\n",
    "overlap.yaml": AREA + "sensor:\n  range_m: 50.0\n  overlap_m: 100.0\n",
    "not-yaml.yaml": AREA + "sensor: [unclosed\n",
    "empty.yaml": "",
    "notes.tlog": "these are my notes, not a log\n" * 10,
    "tiny-step.yaml": AREA + "pattern:\n  step_m: 1.0e-300\n",
    "far.yaml": "area:\n  corners_ne_m: [[1.0e+7, 0], [1.0e+7, 150], [1.00001e+7, 150], "
    "[1.00001e+7, 0]]\n",
    "huge.yaml": "area:\n  corners_ne_m: [[0, -5000], [0, 5000], [5000, 5000], [5000, -5000]]\n",
    "nested.yaml": "a: " + "[" * 5000 + "]" * 5000 + "\n",
    "big.yaml": AREA + "# padding\n" * 20_000,
    "world-no-home.yaml": AREA,
    "world-not-yaml.yaml": "home: [unclosed\n",
    "world-bad-key.yaml": AREA + "hoem: {lat_deg: 47.4, lon_deg: 11.0, alt_m: 2600.0}\n",
}


def run(args: list[str], cwd: pathlib.Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-m", "companion", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


@pytest.fixture
def workdir(tmp_path: pathlib.Path) -> pathlib.Path:
    for name, text in FILES.items():
        (tmp_path / name).write_text(text)
    return tmp_path


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["flyy"], "invalid choice: 'flyy'"),
        ([], "required: command"),
        (["sim", "--speedup", "-1"], "--speedup: '-1' must be a finite number > 0"),
        (["sim", "--speedup", "0"], "--speedup: '0' must be a finite number > 0"),
        (["sim", "--speedup", "inf"], "--speedup: 'inf' must be a finite number > 0"),
        (["sim", "--speedup", "fast"], "--speedup: 'fast' is not a number"),
        (["sim", "--fast", "--speedup", "2"], "--speedup: not allowed with argument --fast"),
        (["sim", "--seed", "one"], "--seed: 'one' is not a whole number"),
        (["sim", "--search", "bad-key.yaml"], "sensor.rnage_m: unknown key"),
        (["sim", "--search", "overlap.yaml"], "sensor.overlap_m: 100 must be less than 2·range_m"),
        (["sim", "--search", "missing.yaml"], "missing.yaml: no such file"),
        (["sim", "--search", "not-yaml.yaml"], "not-yaml.yaml: not valid YAML"),
        (["sim", "--search", "empty.yaml"], "empty.yaml: empty"),
        (["sim", "--world", "missing.yaml"], "--world: missing.yaml: no such file"),
        (["sim", "--search", "tiny-step.yaml"], "pattern.step_m: 1e-300 outside 0.5..50 m"),
        (["sim", "--search", "nested.yaml"], "nested.yaml: not valid YAML: nested too deeply"),
        (["sim", "--search", "big.yaml"], "big.yaml: larger than 100 kB: not a config file"),
        (["sim", "--world", "nested.yaml"], "--world: nested.yaml: not valid YAML: nested too"),
        (["sim", "--world", "."], "--world: .: a directory, not a file"),
        (["sim", "--world", "/dev/zero"], "--world: /dev/zero: not a regular file"),
        (["sim", "--out-dir", ""], "--out-dir: an empty path"),
        (["campaign", "--runs", "1", "--out-dir", " "], "--out-dir: an empty path"),
        (["sim", "--seed", "-5"], "--seed: -5 is negative"),
        (["campaign", "--runs", "1", "--seed", "-1"], "--seed: -1 is negative"),
        (["sim", "--speedup", "5", "--gcs", "udpout:127.0.0.1:0"], "port '0' outside 1..65535"),
        (["sim", "--gcs", "udpout:127.0.0.1:14550"], "--gcs: only with --speedup K"),
        (
            ["sim", "--speedup", "5", "--gcs", "udpout:nonexistent.invalid:14550"],
            "no such host 'nonexistent.invalid'",
        ),
        (["sim", "--search", "far.yaml"], "corners_ne_m[0]: 10000.0 km from home"),
        (["sim", "--search", "huge.yaml"], "50 km² is larger than the 10 km²"),
        (["sim", "--world", "world-no-home.yaml"], "--world: world-no-home.yaml: home: missing"),
        (["sim", "--world", "world-not-yaml.yaml"], "world-not-yaml.yaml: not valid YAML"),
        (["sim", "--world", "world-bad-key.yaml"], "hoem: unknown key"),
        (["sim", "--compid", "1"], "--compid: 1 is the vehicle's"),
        (["sim", "--sysid", "0"], "--sysid: 0 outside 1..255"),
        (["fly", "--connect", "udpin:127.0.0.1:0", "--compid", "158"], "158 is the vehicle's"),
        (["replay", "missing.tlog"], "missing.tlog: no such file"),
        (["replay", "notes.tlog"], "notes.tlog: no MAVLink messages"),
        (["replay", "--to", "bogus", "notes.tlog"], "--to: 'bogus' is not udpout:HOST:PORT"),
        (["replay", "--to", "udpin:127.0.0.1:5", "x.tlog"], "--to: 'udpin:127.0.0.1:5' is not"),
        (["replay", "--to", "udpout:127.0.0.1:99999", "notes.tlog"], "port 99999"),
        (["replay", "--speed", "0", "x.tlog"], "--speed: '0' must be a finite number > 0"),
        (["replay"], "required: tlog"),
        (["fly"], "required: --connect"),
        (["fly", "--connect", "no-such-device"], "--connect: cannot open no-such-device"),
        (["fly", "--connect", "udpin:127.0.0.1:0", "--search", "bad-key.yaml"], "sensor.rnage_m"),
        (["fly", "--connect", "udpin:127.0.0.1:0", "--wait", "-3"], "--wait: '-3' must be"),
        (["sim", "--out-dir", "/proc/no/run"], "--out-dir: /proc/no/run: No such file"),
        (["campaign", "--runs", "1", "--out-dir", "/proc/no"], "--out-dir: /proc/no: No such"),
        (["fly", "--connect", "udpin:127.0.0.1:0", "--out-dir", "/proc/no"], "--out-dir: /proc/no"),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_bad_input_is_one_line_naming_it_and_exit_code_2(
    workdir: pathlib.Path, args: list[str], words: str
) -> None:
    before = sorted(p.name for p in workdir.iterdir())
    proc = run(args, workdir)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("companion: error: ")
    assert words in lines[0]
    assert "Traceback" not in proc.stderr + proc.stdout
    assert proc.stdout == ""
    assert sorted(p.name for p in workdir.iterdir()) == before  # no run folder, no log


def test_help_lists_the_commands(tmp_path: pathlib.Path) -> None:
    proc = run(["--help"], tmp_path)
    assert proc.returncode == 0
    for command in ("fly", "sim", "replay"):
        assert command in proc.stdout


def test_replay_streams_a_log_to_a_ground_station(tmp_path: pathlib.Path) -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    raws = []
    tlog = TlogWriter(tmp_path / "flight.tlog", 1_765_000_000_000_000)
    for i in range(20):
        msg = mavlink.MAVLink_attitude_message(i * 10, 0.0, 0.0, 0.01 * i, 0.0, 0.0, 0.0)
        raw = bytes(msg.pack(mav))
        mav.seq += 1
        raws.append(raw)
        tlog.write(i * 10_000, raw)  # 10 ms apart: 0.19 s of flight
    tlog.close()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(10.0)
        port = gcs.getsockname()[1]
        proc = run(["replay", "flight.tlog", "--to", f"udpout:127.0.0.1:{port}"], tmp_path)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == f"replayed 20 messages to udpout:127.0.0.1:{port}"
        got = [gcs.recv(2048) for _ in raws]
    assert got == raws  # one datagram per message, in order, byte for byte


@pytest.mark.parametrize(
    ("module", "program"), [("companion", "avalanche-companion"), ("sitl", "avalanche-sitl")]
)
def test_both_programs_say_their_version_and_install_as_commands(
    tmp_path: pathlib.Path, module: str, program: str
) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", module, "--version"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    name, version = proc.stdout.split()
    assert name == program and version[0].isdigit()
    command = pathlib.Path(sys.executable).parent / program
    assert command.is_file(), f"{program} is not installed as a command beside {sys.executable}"
    installed = subprocess.run(
        [str(command), "--version"], capture_output=True, text=True, timeout=60, check=False
    )
    assert installed.stdout == proc.stdout


def test_a_bad_gcs_endpoint_for_sim_is_refused_before_anything_starts(
    workdir: pathlib.Path,
) -> None:
    proc = run(["sim", "--speedup", "2", "--gcs", "bogus"], workdir)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        "companion: error: --gcs: 'bogus' is not udpout:HOST:PORT (or udpin:, tcp:, tcpin:)"
    )


def _refused_up_front(workdir: pathlib.Path, gcs: str, why: str) -> None:
    """``sim --gcs GCS``: one line saying ``why``, exit 2, nothing made."""
    proc = run(["sim", "--speedup", "2", "--gcs", gcs], workdir)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == f"companion: error: --gcs: {gcs!r}: {why}"
    assert sorted(p.name for p in workdir.iterdir()) == sorted(FILES)


@pytest.mark.parametrize(
    ("gcs", "why"),
    [
        # 192.0.2.1 is for documentation (RFC 5737): no machine has it to listen on.
        ("udpin:192.0.2.1:14550", "cannot listen there (Cannot assign requested address)"),
        ("tcpin:192.0.2.1:14550", "cannot listen there (Cannot assign requested address)"),
        ("udpout:255.255.255.255:14550", "cannot send there (Permission denied)"),
    ],
)
def test_a_gcs_address_the_sitl_cannot_use_is_refused_before_anything_starts(
    workdir: pathlib.Path, gcs: str, why: str
) -> None:
    # The SITL would stop at start-up on it, and the flight end LINK_LOST (exit 1).
    _refused_up_front(workdir, gcs, why)


def test_a_tcp_gcs_with_nothing_listening_is_refused_before_anything_starts(
    workdir: pathlib.Path,
) -> None:
    # ``tcp:`` makes the SITL a client of the ground station's server: without one it would
    # stop at start-up, and the flight end LINK_LOST (exit 1) for a mistyped port.
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed below: nothing listens there
    _refused_up_front(
        workdir, f"tcp:127.0.0.1:{port}", "no ground station listens there (Connection refused)"
    )


def test_fly_to_a_tcp_port_nothing_listens_on_is_one_line(workdir: pathlib.Path) -> None:
    """pymavlink printed its retries ("[Errno 111] Connection refused sleeping") above it."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed below: nothing listens there
    proc = run(["fly", "--connect", f"tcp:127.0.0.1:{port}"], workdir)
    assert proc.returncode == 2, proc.stderr
    assert (proc.stdout, proc.stderr) == (
        "",
        f"companion: error: --connect: cannot open tcp:127.0.0.1:{port}: "
        "[Errno 111] Connection refused\n",
    )


def _run_folder(tmp: pathlib.Path, outcome: str | None, config_path: pathlib.Path) -> pathlib.Path:
    """A fly run folder: its saved state for the config in ``config_path`` (and a report)."""
    run_dir = tmp / "run"
    run_dir.mkdir()
    state = MissionState(
        "search", (0.0, 0.0), 12.0, False, 30.0,
        config_digest=config_digest(load_search_config(config_path)),
    )  # fmt: skip
    (run_dir / STATE_FILE).write_text(json.dumps(state.to_json()))
    if outcome is not None:
        (run_dir / "report.json").write_text(json.dumps({"outcome": outcome}))
    return run_dir


def _victim_json(channel: int) -> dict[str, object]:
    estimate = {
        "pos_ned_m": [40.0, 10.0, 2.0], "uncertainty_m": 1.9, "moment_ned": None,
        "method": "dipole-fit", "n_readings": 120, "sigma_ned_m": [0.8, 0.8, 0.3],
    }  # fmt: skip
    return {
        "id": 1, "channel": channel, "estimate": estimate, "baseline": estimate,
        "time_found_s": 95.0, "geodetic": {"lat_deg": 47.4214, "lon_deg": 10.9851, "alt_m": 2598.0},
        "marked": True,
    }  # fmt: skip


def test_a_resume_that_never_hears_the_vehicle_keeps_the_saved_search(
    tmp_path: pathlib.Path,
) -> None:
    # An interrupted search with one victim found; the vehicle is not there when resumed.
    tiny = REPO / "tests" / "e2e" / "data" / "tiny_search.yaml"
    run_dir = _run_folder(tmp_path, "INTERRUPTED", tiny)
    state = json.loads((run_dir / STATE_FILE).read_text())
    state["victims"] = [_victim_json(3)]
    (run_dir / STATE_FILE).write_text(json.dumps(state))
    fly = ["fly", "--connect", "udpin:127.0.0.1:0", "--wait", "1", "--search", str(tiny)]
    proc = run([*fly, "--resume", str(run_dir)], tmp_path)
    assert proc.returncode == 1, proc.stderr
    report = json.loads((run_dir / "report.json").read_text())
    assert report["outcome"] == "ERROR"
    # The victim found before is still reported, and the saved search is as it was:
    assert [v["estimate_ned_m"] for v in report["victims"]] == [[40.0, 10.0, 2.0]]
    after = json.loads((run_dir / STATE_FILE).read_text())
    assert MissionState.from_json(after, "after") == MissionState.from_json(state, "before")
    # so that the next resume starts from the same point, the earlier report kept beside.
    assert json.loads((run_dir / "report-before-resume-1.json").read_text()) == {
        "outcome": "INTERRUPTED"
    }


@pytest.mark.parametrize("tty", [True, False], ids=["terminal", "file"])
def test_only_the_terminal_bar_asks_for_the_coverage_so_far(
    monkeypatch: pytest.MonkeyPatch, tty: bool
) -> None:
    """On a terminal the bar shows the coverage so far; written to a file, the phase lines do
    not, and then nothing is measured for them (the mission's ``measure_progress``)."""

    class Stderr(io.StringIO):
        def isatty(self) -> bool:
            return tty

    monkeypatch.setattr(sys, "stderr", Stderr())
    assert TerminalProgress().shows_coverage is tty


def test_a_closed_stderr_is_no_internal_error(tmp_path: pathlib.Path) -> None:
    """``companion fly ... 2>&-``: the progress display and the messages go nowhere, the flight
    (here: no vehicle to hear) ends as it would with them, its report written."""
    tiny = REPO / "tests" / "e2e" / "data" / "tiny_search.yaml"
    fly = ["fly", "--connect", "udpin:127.0.0.1:0", "--wait", "1", "--search", str(tiny)]
    proc = subprocess.run(
        [sys.executable, "-m", "companion", *fly, "--out-dir", str(tmp_path / "run")],
        cwd=tmp_path,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        stdout=subprocess.PIPE,
        preexec_fn=lambda: os.close(2),  # in the child: its stderr closed, as by 2>&-
        text=True,
        timeout=60,
        check=False,
    )
    assert "internal error" not in proc.stdout
    assert proc.returncode == 1 and "Fault LINK_LOST" in proc.stdout, proc.stdout
    assert json.loads((tmp_path / "run" / "report.json").read_text())["outcome"] == "ERROR"


def test_a_state_file_of_binary_garbage_is_one_line(tmp_path: pathlib.Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / STATE_FILE).write_bytes(bytes(range(256)) * 8)
    proc = run(["fly", "--connect", "udpin:127.0.0.1:0", "--resume", str(run_dir)], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"companion: error: --resume: {run_dir / STATE_FILE}: not text (not a mission state)"
    )


def test_resume_refuses_a_finished_search_and_another_config(tmp_path: pathlib.Path) -> None:
    tiny = REPO / "tests" / "e2e" / "data" / "tiny_search.yaml"
    fly = ["fly", "--connect", "udpin:127.0.0.1:0"]
    done = _run_folder(tmp_path, "ALL_FOUND", tiny)
    proc = run([*fly, "--search", str(tiny), "--resume", str(done)], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"companion: error: --resume: the search in {done} is complete (ALL_FOUND): "
        "nothing to resume"
    )
    assert json.loads((done / "report.json").read_text()) == {"outcome": "ALL_FOUND"}
    # The same folder with the default search config instead of the one it was flown with.
    (done / "report.json").unlink()
    proc = run([*fly, "--resume", str(done)], tmp_path)
    assert proc.returncode == 2
    assert "was flown with another search config: give it the same --search" in proc.stderr


@pytest.mark.parametrize(
    ("command", "held"),
    [
        (["sim", "--fast"], "report.json"),
        (["sim", "--fast"], "campaign.json"),  # a campaign's folder
        (["sim", "--fast"], "flight-resume-1.tlog"),
        (["fly", "--connect", "udpin:127.0.0.1:0"], "flight.tlog"),
        (["campaign", "--runs", "1"], "campaign.json"),
        (["campaign", "--runs", "1"], "mission_state.json"),  # a flight's folder
        (["campaign", "--runs", "1"], "runs.jsonl"),  # a campaign killed before its summary
    ],
)
def test_a_folder_holding_a_run_is_not_written_over(
    tmp_path: pathlib.Path, command: list[str], held: str
) -> None:
    earlier = tmp_path / "earlier"
    earlier.mkdir()
    (earlier / held).write_text("the earlier run's")
    proc = run([*command, "--out-dir", str(earlier)], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"companion: error: --out-dir: {earlier} already holds a run")
    assert len(proc.stderr.strip().splitlines()) == 1
    assert [p.name for p in earlier.iterdir()] == [held]
    assert (earlier / held).read_text() == "the earlier run's"


def test_a_campaign_killed_before_its_summary_is_not_written_over(tmp_path: pathlib.Path) -> None:
    earlier = tmp_path / "killed"
    (earlier / "seed-00001").mkdir(parents=True)
    (earlier / "seed-00001" / "flight.tlog").write_text("its log")
    proc = run(["campaign", "--runs", "1", "--out-dir", str(earlier)], tmp_path)
    assert proc.returncode == 2
    assert "already holds a run (seed-00001)" in proc.stderr
    assert (earlier / "seed-00001" / "flight.tlog").read_text() == "its log"


def test_a_rebuilt_report_does_not_replace_the_flights_own(tmp_path: pathlib.Path) -> None:
    flight = tmp_path / "flight"
    flight.mkdir()
    (flight / "flight.tlog").write_bytes(b"")
    (flight / "report.json").write_text('{"outcome": "ALL_FOUND"}')
    proc = run(["report", str(flight / "flight.tlog"), "--out-dir", str(flight)], tmp_path)
    assert proc.returncode == 2
    assert "already holds a run (flight.tlog)" in proc.stderr
    assert (flight / "report.json").read_text() == '{"outcome": "ALL_FOUND"}'


def test_ctrl_c_before_any_vehicle_is_heard_ends_at_once(tmp_path: pathlib.Path) -> None:
    out = tmp_path / "never"
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "companion", "fly", "--connect", "udpin:127.0.0.1:0"),
            *("--wait", "60", "--out-dir", str(out)),
        ],
        cwd=tmp_path,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30.0
        while not (out / "flight.tlog").exists():  # waiting for the vehicle's first heartbeat
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.5)
        stopped = time.monotonic()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=10)  # not the 60 s --wait
        assert time.monotonic() - stopped < 5.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 130
    assert json.loads((out / "report.json").read_text())["outcome"] == "INTERRUPTED"
