"""Campaigns of seeded missions: on the local process pool and on a real Dask cluster."""

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from companion import child
from tests.e2e.mavclient import REPO, companion, processes_naming

DATA = pathlib.Path(__file__).parent / "data"
# The point is the campaign, not the search: the smallest world with a whole mission.
TINY = ("--search", str(DATA / "tiny_search.yaml"), "--world", str(DATA / "tiny_world.yaml"))


def _campaign(*args: str, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    return companion("campaign", *args, timeout=timeout)


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("campaign") / "local"
    res = _campaign("--runs", "2", "--workers", "2", "--seed", "1", *TINY, "--out-dir", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    return out


def test_a_local_campaign_summarises_every_seeded_run(local: pathlib.Path) -> None:
    summary = json.loads((local / "campaign.json").read_text())
    assert summary["runs"] == 2
    assert summary["seeds"] == [1, 2]
    assert summary["outcomes"] == {"ALL_FOUND": 2}
    assert summary["victims_found"] == summary["victims_expected"] == 2
    assert summary["recall"] == 1.0
    l1 = summary["error_m"]["l1"]
    # The realistic world: a GNSS wandering 0.8 m per axis, the barometer 0.25 m.
    assert 0.0 < l1["p50"] <= l1["p90"] <= l1["p100"] < 6.0
    assert summary["mission_time_s"]["mean"] > 60.0
    runs = [json.loads(line) for line in (local / "runs.jsonl").read_text().splitlines()]
    assert [r["seed"] for r in runs] == [1, 2]
    for seed in (1, 2):
        report = json.loads((local / f"seed-{seed:05d}" / "report.json").read_text())
        assert report["seed"] == seed
        assert (local / f"seed-{seed:05d}" / "flight.tlog").stat().st_size > 0
    runtime = json.loads((local / "runtime.json").read_text())
    assert runtime["workers"] == 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def dask_cluster(tmp_path: pathlib.Path) -> Iterator[str]:
    """A Dask scheduler and one worker process with two single-threaded workers."""
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = [open(tmp_path / name, "w") for name in ("scheduler.log", "worker.log")]  # noqa: SIM115
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--no-dashboard",
            ],
            cwd=REPO,
            stdout=logs[0],
            stderr=subprocess.STDOUT,
        )
    ]
    deadline = time.monotonic() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if time.monotonic() > deadline or procs[0].poll() is not None:
                raise RuntimeError("the Dask scheduler did not start") from None
            time.sleep(0.2)  # waiting for a process to start, not for the simulation
    procs.append(
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "distributed.cli.dask_worker",
                address,
                "--nworkers",
                "2",
                "--nthreads",
                "1",
                "--no-dashboard",
            ],
            cwd=REPO,
            stdout=logs[1],
            stderr=subprocess.STDOUT,
        )
    )
    try:
        yield address
    finally:
        for p in reversed(procs):
            child.stop(p, 20.0)
        for f in logs:
            f.close()


def test_a_dask_campaign_gives_the_same_summary_as_the_local_pool(
    local: pathlib.Path, dask_cluster: str, tmp_path: pathlib.Path
) -> None:
    out = tmp_path / "dask"
    res = _campaign(
        "--runs", "2", "--scheduler", dask_cluster, "--seed", "1", *TINY, "--out-dir", str(out)
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert (out / "campaign.json").read_bytes() == (local / "campaign.json").read_bytes()


@pytest.mark.parametrize(
    "args, field",
    [
        (("--runs", "0"), "--runs"),
        (("--runs", "100001"), "--runs"),  # not a million futures before the first run
        (("--runs", "2", "--workers", "0"), "--workers"),
        (("--runs", "2", "--scheduler", "localhost:8786"), "--scheduler"),
    ],
)
def test_bad_campaign_flags_are_one_line_errors(args: tuple[str, ...], field: str) -> None:
    res = _campaign(*args, timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in res.stderr


def test_no_scheduler_at_the_address_is_a_one_line_error(tmp_path: pathlib.Path) -> None:
    res = _campaign(
        "--runs",
        "1",
        "--scheduler",
        f"tcp://127.0.0.1:{_free_port()}",
        *TINY,
        "--out-dir",
        str(tmp_path / "none"),
        timeout=120,
    )
    assert res.returncode == 2
    assert "no Dask scheduler" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize(
    "how",
    ["ctrl-c at a terminal", "ctrl-c twice", "sigterm", "sigkill"],
    ids=lambda how: how.replace(" ", "-"),
)
def test_a_stopped_campaign_keeps_the_runs_done_and_leaves_no_process(
    tmp_path: pathlib.Path, how: str
) -> None:
    out = tmp_path / "stopped"
    log = (tmp_path / "out.txt").open("w")
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "companion", "campaign", "--runs", "8", "--workers", "2"),
            *(*TINY, "--out-dir", str(out)),
        ],
        cwd=REPO,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    try:
        deadline = time.monotonic() + 300.0
        while "[1/8]" not in (tmp_path / "out.txt").read_text():
            assert proc.poll() is None and time.monotonic() < deadline, "no run ended"
            time.sleep(0.05)
        if how.startswith("ctrl-c"):
            os.killpg(proc.pid, signal.SIGINT)  # the campaign, its workers and their SITLs
            if how == "ctrl-c twice":
                time.sleep(0.3)  # while the workers end their runs: kills them
                os.killpg(proc.pid, signal.SIGINT)
        else:
            os.kill(proc.pid, signal.SIGTERM if how == "sigterm" else signal.SIGKILL)
        code = proc.wait(timeout=60)
        deadline = time.monotonic() + 10.0
        while processes_naming(str(out)) and time.monotonic() < deadline:
            time.sleep(0.05)
        left = processes_naming(str(out))
        assert left == [], [pathlib.Path(f"/proc/{p}/cmdline").read_bytes()[:300] for p in left]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        log.close()
    said = (tmp_path / "out.txt").read_text()
    assert "Traceback" not in said
    if how == "sigkill":
        return  # nothing can be written; nothing is left running
    assert code == 130, said
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["interrupted"] is True and summary["runs_asked"] == 8
    runs = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert 1 <= summary["runs"] == len(runs) < 8
    assert [r["seed"] for r in runs] == summary["seeds"]
    assert f"the summary is of the {summary['runs']} of 8 runs done" in said
