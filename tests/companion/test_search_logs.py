"""The logs of one search in its run folder: the first flight's and each take-over's, in order."""

import pathlib

from companion.__main__ import _flight_log
from companion.rebuild import logs_up_to, search_logs
from companion.resume import MissionState


def touch(folder: pathlib.Path, *names: str) -> None:
    for name in names:
        (folder / name).write_bytes(b"")


def test_take_overs_are_in_flight_order_not_name_order(tmp_path: pathlib.Path) -> None:
    touch(tmp_path, "flight.tlog", *(f"flight-resume-{n}.tlog" for n in (1, 2, 10, 3)))
    touch(tmp_path, "flight-resume-x.tlog", "flight-resume-4.tlog.bak")
    names = [p.name for p in search_logs(tmp_path)]
    assert names == [
        "flight.tlog",
        "flight-resume-1.tlog",
        "flight-resume-2.tlog",
        "flight-resume-3.tlog",
        "flight-resume-10.tlog",
    ]


def test_a_take_overs_log_brings_the_earlier_ones_and_no_later(tmp_path: pathlib.Path) -> None:
    touch(tmp_path, "flight.tlog", "flight-resume-1.tlog", "flight-resume-2.tlog")
    assert [p.name for p in logs_up_to(tmp_path / "flight-resume-1.tlog")] == [
        "flight.tlog",
        "flight-resume-1.tlog",
    ]
    assert logs_up_to(tmp_path / "flight.tlog") == [tmp_path / "flight.tlog"]
    # A log copied elsewhere, or renamed: itself only.
    assert logs_up_to(tmp_path / "copy.tlog") == [tmp_path / "copy.tlog"]


def test_the_next_take_over_never_writes_over_a_log(tmp_path: pathlib.Path) -> None:
    # flight-resume-1.tlog deleted: counting the logs would name the next one -2 again.
    touch(tmp_path, "flight.tlog", "flight-resume-2.tlog")
    state = MissionState("SEARCH", (0.0, 0.0), 0.0, False, 0.0)
    resumed, tlog = _flight_log(tmp_path, state)
    try:
        assert tlog.path.name == "flight-resume-3.tlog"
        assert resumed is not None
    finally:
        tlog.close()
    assert (tmp_path / "flight-resume-2.tlog").read_bytes() == b""
