"""The logs of one search in its run folder: the first flight's and each take-over's, in order."""

import logging
import math
import pathlib
import re

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, geodetic_from_ned
from companion.__main__ import _flight_log
from companion.rebuild import _Flight, _not_continued, _read, logs_up_to, search_logs
from companion.resume import MissionState, ResumeError
from companion.tlog import TlogWriter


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


def test_a_take_overs_earlier_log_deleted_is_said(
    tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture
) -> None:
    touch(tmp_path, "flight-resume-2.tlog")
    with caplog.at_level(logging.WARNING):
        assert logs_up_to(tmp_path / "flight-resume-2.tlog") == [tmp_path / "flight-resume-2.tlog"]
    (said,) = [r.getMessage() for r in caplog.records]
    assert said.endswith(
        "flight-resume-2.tlog: the search's flight.tlog and flight-resume-1.tlog are not beside it"
    )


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


def flight(
    first_s: float,
    last_s: float,
    origin: Geodetic,
    ends: tuple[str, ...] = (),
    search_id: str | None = None,
) -> _Flight:
    f = _Flight(first_s=first_s, origin=origin, ends=[(e, 1, 2) for e in ends], search_id=search_id)
    f.decoder.telemetry.time_s = last_s
    return f


HOME = Geodetic(47.4210, 10.9850, 2600.0)


def test_a_take_over_continues_one_vehicles_unfinished_search_at_one_site() -> None:
    a, b = pathlib.Path("flight.tlog"), pathlib.Path("flight-resume-1.tlog")
    earlier = (a, flight(10.0, 300.0, HOME))
    # The same vehicle's clock running on, the same home (to a few millimetres): a take-over.
    assert _not_continued(earlier, (b, flight(300.4, 600.0, HOME))) is None
    restarted = _not_continued(earlier, (b, flight(12.0, 200.0, HOME)))
    assert restarted == (
        "flight-resume-1.tlog cannot continue flight.tlog: its vehicle's clock starts at 12.0 s, "
        "before flight.tlog ended (300.0 s): another vehicle, or one restarted"
    )
    elsewhere = _not_continued(
        earlier, (b, flight(301.0, 600.0, geodetic_from_ned(HOME, 30.0, -40.0, 0.0)))
    )
    assert (
        elsewhere
        == "flight-resume-1.tlog cannot continue flight.tlog: its home is 50 m from that one"
    )
    done = _not_continued(
        (a, flight(10.0, 300.0, HOME, ("ALL_FOUND",))), (b, flight(301.0, 600.0, HOME))
    )
    assert (
        done == "flight-resume-1.tlog cannot continue flight.tlog: that search had ended ALL_FOUND"
    )
    # A search that ended otherwise (the link lost, a low battery) may be taken over.
    assert (
        _not_continued(
            (a, flight(10.0, 300.0, HOME, ("INTERRUPTED",))), (b, flight(301.0, 600.0, HOME))
        )
        is None
    )


def test_a_take_over_joins_only_its_own_searchs_log() -> None:
    """Another search at the same home, stopped (not complete), its clock ending before the
    take-over's began: every other check passes, and its victims were rebuilt as the
    take-over's own (ALL_FOUND, exit 0). The searches' names tell them apart."""
    a, b = pathlib.Path("flight.tlog"), pathlib.Path("flight-resume-1.tlog")
    other = (a, flight(10.0, 300.0, HOME, ("INTERRUPTED",), search_id="0123456789ab"))
    assert _not_continued(other, (b, flight(301.0, 600.0, HOME, search_id="ba9876543210"))) == (
        "flight-resume-1.tlog cannot continue flight.tlog: it is search ba9876543210's log, "
        "that one search 0123456789ab's"
    )
    own = (a, flight(10.0, 300.0, HOME, ("INTERRUPTED",), search_id="ba9876543210"))
    assert _not_continued(own, (b, flight(301.0, 600.0, HOME, search_id="ba9876543210"))) is None


def test_records_cut_out_show_as_gaps_in_the_sequence_numbers(
    tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Whole records cut out of a log leave every checksum valid: the sequence numbers of
    what the companion sent (all of it logged) show the cut, and the vehicle's too (which a
    lossy link also leaves)."""
    path = tmp_path / "flight.tlog"
    tlog = TlogWriter(path, 1_765_000_000_000_000)
    encoders = {c: mavlink.MAVLink(None, srcSystem=1, srcComponent=c) for c in (1, 191)}
    for k in range(600):
        for mav in encoders.values():
            msg = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
            raw = bytes(msg.pack(mav))
            mav.seq = (mav.seq + 1) % 256
            if not 200 <= k < 300:  # a hundred of each cut out
                tlog.write(k * 20_000, raw)
    tlog.close()
    with caplog.at_level(logging.WARNING):
        _read(path)
    said = [r.getMessage() for r in caplog.records]
    assert any("at least 100 of the companion's own messages are missing" in m for m in said)
    assert any("at least 100 of the vehicle's messages are missing" in m for m in said)


@pytest.mark.parametrize(
    ("key", "value", "words"),
    [
        ("vehicle_boot_unix_s", math.nan, "vehicle_boot_unix_s nan is not a time"),
        ("vehicle_boot_unix_s", math.inf, "vehicle_boot_unix_s inf is not a time"),
        ("search_id", "SEARCH 1 RESUMED", "search_id 'SEARCH 1 RESUMED' is not a search's name"),
    ],
)
def test_a_state_file_edited_to_nonsense_is_refused(key: str, value: object, words: str) -> None:
    data = {**MissionState("search", (0.0, 0.0), 12.0, False, 5.0).to_json(), key: value}
    with pytest.raises(ResumeError, match=re.escape(words)):
        MissionState.from_json(data, "mission_state.json")


def test_a_state_from_before_searches_were_named_takes_its_logs_name(
    tmp_path: pathlib.Path,
) -> None:
    """Without it, the take-over named itself anew, and report then refused to join its log
    to the first one."""
    tlog = TlogWriter(tmp_path / "flight.tlog", 1_765_000_000_000_000)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    text = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, b"SEARCH 0123456789ab")
    tlog.write(1_000_000, bytes(text.pack(mav)))
    tlog.close()
    state = MissionState("search", (0.0, 0.0), 12.0, False, 5.0)  # no search_id
    resumed, new_log = _flight_log(tmp_path, state)
    new_log.close()
    assert resumed is not None and resumed.state.search_id == "0123456789ab"
