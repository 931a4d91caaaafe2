"""A link that loses, delays, repeats and drops out, in simulation time (issue 9).

``companion sim --fast`` with the SITL's link faults: real UDP between the two processes,
the faults decided on the simulation clock from the seed, so a faulty run is as reproducible
as a clean one. The full-size figures (loss, latency, an outage, ten seeds each) are
``python -m benchmarks.bench_links`` and the README's table.
"""

import json
import pathlib
import re
import subprocess

import numpy as np
import pytest

from companion.tlog import read_tlog
from tests.e2e.mavclient import companion

DATA = pathlib.Path(__file__).parent / "data"
TINY = ("--search", str(DATA / "tiny_search.yaml"), "--world", str(DATA / "tiny_world.yaml"))


def _sim(out: pathlib.Path, *faults: str, seed: int = 1) -> subprocess.CompletedProcess[str]:
    return companion("sim", "--fast", "--seed", str(seed), *TINY, *faults, "--out-dir", str(out))


def _report(out: pathlib.Path) -> dict[str, object]:
    return json.loads((out / "report.json").read_text())


def _lost(out: pathlib.Path) -> tuple[int, int]:
    """(lost, sent) datagrams, from the SITL's closing line."""
    text = (out / "sitl" / "sitl.log").read_text()
    m = re.search(r"link faults: (\d+) of (\d+) datagrams lost", text)
    assert m is not None, text
    return int(m.group(1)), int(m.group(2))


def test_a_lossy_slow_link_still_finds_the_victim_and_repeats_itself(
    tmp_path: pathlib.Path,
) -> None:
    runs = [tmp_path / "a", tmp_path / "b"]
    for out in runs:
        res = _sim(out, "--link-loss", "0.2", "--link-latency", "0.1")
        assert res.returncode == 0, res.stdout + res.stderr
    report = _report(runs[0])
    assert report["outcome"] == "ALL_FOUND"
    lost, sent = _lost(runs[0])
    assert 0.17 <= lost / sent <= 0.23
    # Faults drawn on the simulation clock from the seed: the same run twice.
    assert (runs[0] / "report.json").read_bytes() == (runs[1] / "report.json").read_bytes()


def test_a_ten_second_outage_is_ridden_out(tmp_path: pathlib.Path) -> None:
    res = _sim(tmp_path, "--link-outage", "30:10")
    assert res.returncode == 0, res.stdout + res.stderr
    assert _report(tmp_path)["outcome"] == "ALL_FOUND"
    assert "link: back after 10 s" in res.stderr or "link: back after 10.0 s" in res.stderr
    # What the companion heard: no position from the vehicle for the outage's 10 s, and
    # positions before and after it.
    times = np.array(
        [
            item.msg.time_boot_ms / 1000.0
            for item in read_tlog(tmp_path / "flight.tlog")
            if item.msg.get_type() == "LOCAL_POSITION_NED" and item.msg.get_srcComponent() == 1
        ]
    )
    gaps = np.diff(times)
    assert gaps.max() == pytest.approx(10.25, abs=0.3)
    assert times[np.argmax(gaps)] == pytest.approx(30.0, abs=0.3)


def test_duplicated_datagrams_change_nothing_the_report_says(tmp_path: pathlib.Path) -> None:
    clean, doubled = tmp_path / "clean", tmp_path / "doubled"
    assert _sim(clean).returncode == 0
    res = _sim(doubled, "--link-duplicate", "0.3")
    assert res.returncode == 0, res.stdout + res.stderr
    a, b = _report(clean), _report(doubled)
    assert b["outcome"] == "ALL_FOUND"
    # The same victim found (its buried transmitter, the truth it is scored against).
    truths = [[v["truth_ned_m"] for v in r["victims"]] for r in (a, b)]  # type: ignore[attr-defined]
    assert truths[0] == truths[1] and len(truths[0]) == 1
    readings = [
        item.msg
        for item in read_tlog(doubled / "flight.tlog")
        if item.msg.get_type() == "DEBUG_FLOAT_ARRAY"
    ]
    assert len(readings) > len({bytes(m.get_msgbuf()) for m in readings})  # repeats came in


@pytest.mark.parametrize(
    ("flag", "value", "says"),
    [
        ("--link-loss", "1", "--link-loss: 1.0 is not a probability in [0, 1)"),
        ("--link-latency", "-1", "--link-latency: -1.0 s outside 0..10 s"),
        ("--link-outage", "150", "--link-outage: '150' is not T0:DUR (seconds)"),
        ("--link-duplicate", "x", "--link-duplicate: invalid float value: 'x'"),
    ],
)
def test_a_bad_fault_option_is_one_line_and_nothing_starts(
    tmp_path: pathlib.Path, flag: str, value: str, says: str
) -> None:
    out = tmp_path / "run"
    res = _sim(out, flag, value)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], res.stderr
    assert not out.exists()
