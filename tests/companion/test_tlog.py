"""Flight logs: written on the vehicle's clock, read back whole or from a damaged file, replayed.

A tlog is what MAVProxy, QGroundControl and pymavlink read: an 8-byte big-endian microsecond
stamp before every message. The stamps are the run's start plus the vehicle's time, so a log of
a run faster than real time replays at the pace the vehicle flew.
"""

import logging
import os
import pathlib
from dataclasses import dataclass, field

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.tlog import TlogError, TlogWriter, read_tlog, replay
from companion.vehicle import VehicleLink
from tests.companion.scripted import ScriptedVehicle

START_US = 1_765_000_000_000_000  # the run's start, Unix microseconds
START_S = START_US / 1e6


def messages(times_s: list[float]) -> list[tuple[int, bytes, mavlink.MAVLink_message]]:
    """(vehicle time µs, raw bytes, message) for a mixed stream at these vehicle times."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for i, t in enumerate(times_s):
        ms = round(t * 1000)
        kind = i % 3
        if kind == 0:
            msg = mavlink.MAVLink_attitude_message(ms, 0.01 * i, -0.02, 1.5, 0.0, 0.0, 0.1)
        elif kind == 1:
            msg = mavlink.MAVLink_local_position_ned_message(ms, i, 2.0 * i, -10.0, 1.0, 0, 0)
        else:
            msg = mavlink.MAVLink_statustext_message(6, f"line {i}".encode())
        raw = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        out.append((round(t * 1e6), raw, msg))
    return out


def write(path: pathlib.Path, times_s: list[float]) -> list[tuple[int, bytes, object]]:
    stream = messages(times_s)
    tlog = TlogWriter(path, START_US)
    for t_us, raw, _ in stream:
        tlog.write(t_us, raw)
    tlog.close()
    return stream


TIMES = [0.0, 0.02, 0.04, 0.5, 0.5, 1.25, 3.0, 3.04, 10.0, 61.5]


def test_a_written_log_reads_back_on_the_flights_clock(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    logged = list(read_tlog(path))
    assert [m.msg.get_msgbuf() for m in logged] == [raw for _, raw, _ in stream]
    for item, t in zip(logged, TIMES, strict=True):
        assert item.timestamp_s == pytest.approx(START_S + t, abs=1e-6)
    assert [m.msg.get_type() for m in logged][:3] == [
        "ATTITUDE",
        "LOCAL_POSITION_NED",
        "STATUSTEXT",
    ]


def test_the_file_is_a_plain_sequence_of_stamped_messages(tmp_path: pathlib.Path) -> None:
    """What every tlog reader expects: stamp (8 bytes, big-endian µs), message, stamp, ..."""
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    data = path.read_bytes()
    pos = 0
    for t_us, raw, _ in stream:
        assert int.from_bytes(data[pos : pos + 8], "big") == START_US + t_us
        assert data[pos + 8 : pos + 8 + len(raw)] == raw
        pos += 8 + len(raw)
    assert pos == len(data)


def record_offsets(stream: list[tuple[int, bytes, object]]) -> list[int]:
    out, pos = [], 0
    for _, raw, _ in stream:
        out.append(pos)
        pos += 8 + len(raw)
    return out


def test_a_log_cut_short_still_yields_every_whole_message(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    data = path.read_bytes()
    last = 8 + len(stream[-1][1])
    for cut in (1, 3, 9, last - 1):  # the crash came in the middle of the last record
        path.write_bytes(data[:-cut])
        logged = list(read_tlog(path))
        assert len(logged) == len(TIMES) - 1, cut
        assert logged[-1].timestamp_s == pytest.approx(START_S + TIMES[-2], abs=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_garbage_after_the_last_record_is_ignored(tmp_path: pathlib.Path, seed: int) -> None:
    path = tmp_path / "flight.tlog"
    write(path, TIMES)
    with path.open("ab") as f:
        f.write(np.random.default_rng(seed).bytes(200))
    logged = list(read_tlog(path))
    assert len(logged) >= len(TIMES)
    assert [m.timestamp_s for m in logged[: len(TIMES)]] == pytest.approx(
        [START_S + t for t in TIMES], abs=1e-6
    )


@pytest.mark.parametrize(
    ("where", "how"),
    [(4, "flip-payload"), (4, "flip-stamp"), (6, "drop-bytes"), (2, "flip-crc")],
)
def test_a_damaged_record_loses_itself_not_the_log(
    tmp_path: pathlib.Path, where: int, how: str
) -> None:
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    data = bytearray(path.read_bytes())
    at = record_offsets(stream)[where]
    raw_len = len(stream[where][1])
    if how == "flip-payload":
        data[at + 8 + 12] ^= 0xFF
    elif how == "flip-stamp":
        data[at + 2] ^= 0xFF
    elif how == "drop-bytes":
        del data[at + 10 : at + 14]
    else:
        data[at + 8 + raw_len - 1] ^= 0x55
    path.write_bytes(bytes(data))
    logged = list(read_tlog(path))
    stamps = [m.timestamp_s - START_S for m in logged]
    # At most the damaged record and its neighbour are lost; every other one is intact.
    assert len(logged) >= len(TIMES) - 2
    kept = [round(s, 6) for s in stamps]
    for i, t in enumerate(TIMES):
        if abs(i - where) > 1:
            assert round(t, 6) in kept, (i, t, kept)
    assert stamps == sorted(stamps)


@pytest.mark.parametrize("where", ["before", "middle", "after"])
@pytest.mark.parametrize("size", [1000, 20_000])
def test_noise_anywhere_costs_its_own_bytes_and_is_said(
    tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture, where: str, size: int
) -> None:
    """Random bytes in front of a good log, over its middle or after it (a disk's garbage, a
    log written over): every message outside them is read, and the damage is said. Before,
    1,000 bytes after a good log made it "no MAVLink messages", and in front of one made the
    rebuild find no victims."""
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    data = path.read_bytes()
    noise = np.random.default_rng(size).bytes(size)
    offsets = record_offsets(stream)
    cut = offsets[5]  # over nothing: inserted between two records
    damaged = {
        "before": noise + data,
        "middle": data[:cut] + noise + data[cut:],
        "after": data + noise,
    }[where]
    path.write_bytes(damaged)
    with caplog.at_level(logging.WARNING):
        logged = list(read_tlog(path))
    assert [round(m.timestamp_s - START_S, 6) for m in logged] == TIMES
    said = " ".join(r.getMessage() for r in caplog.records)
    if where == "after":
        assert f"its last {size} bytes are no whole message" in said
    else:
        assert f"skipped {size} bytes in 1 places" in said


@pytest.mark.parametrize("which", [0, 4, len(TIMES) - 1])
def test_a_corrupt_stamp_costs_its_time_not_its_message(
    tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture, which: int
) -> None:
    """The stamp is outside the checksum: the message is good. Before, a corrupt first stamp
    was kept and the good second message dropped (and a replay then sent all at once)."""
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    data = bytearray(path.read_bytes())
    data[record_offsets(stream)[which] + 1] ^= 0x40  # decades away
    path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING):
        logged = list(read_tlog(path))
    assert len(logged) == len(TIMES)
    expected = list(TIMES)
    expected[which] = TIMES[which - 1] if which > 0 else TIMES[1]
    assert [round(m.timestamp_s - START_S, 6) for m in logged] == expected
    (warning,) = [r.getMessage() for r in caplog.records]
    assert f"1 messages had a corrupt timestamp (the first is message {which + 1})" in warning


def test_records_repeated_are_said(
    tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    data = path.read_bytes()
    at = record_offsets(stream)
    path.write_bytes(data[: at[7]] + data[at[3] : at[7]] + data[at[7] :])
    with caplog.at_level(logging.WARNING):
        logged = list(read_tlog(path))
    assert len(logged) == len(TIMES) + 4
    (warning,) = [r.getMessage() for r in caplog.records]
    assert "its time runs backwards 1 times (the first at message 8)" in warning


def test_a_capture_without_stamps_is_named_not_read_as_noise(tmp_path: pathlib.Path) -> None:
    """pymavlink's own log of a connection opened to write: frames back to back. It printed a
    warning per message, then called itself "not a flight of this companion"."""
    path = tmp_path / "capture.tlog"
    path.write_bytes(b"".join(raw for _, raw, _ in messages(TIMES)))
    with pytest.raises(TlogError) as err:
        list(read_tlog(path))
    assert str(err.value) == (
        f"{path}: MAVLink messages with no timestamps (a raw capture), not a tlog: record one "
        "with MAVProxy (--logfile) or QGroundControl's telemetry log"
    )


def test_a_whole_log_is_read_without_a_warning(
    tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "flight.tlog"
    write(path, TIMES)
    with caplog.at_level(logging.WARNING):
        assert len(list(read_tlog(path))) == len(TIMES)
    assert caplog.records == []


def test_a_log_appended_to_days_later_keeps_both_sessions(tmp_path: pathlib.Path) -> None:
    """MAVProxy appends to its log on a restart: a real jump is near the message after it, and
    costs nothing (a corrupt stamp is far from both its neighbours)."""
    first, second = tmp_path / "a.tlog", tmp_path / "b.tlog"
    write(first, TIMES)
    later = TlogWriter(second, START_US + 2 * 86_400_000_000)
    for t_us, raw, _ in messages(TIMES):
        later.write(t_us, raw)
    later.close()
    both = tmp_path / "flight.tlog"
    both.write_bytes(first.read_bytes() + second.read_bytes())
    stamps = [m.timestamp_s - START_S for m in read_tlog(both)]
    assert stamps[: len(TIMES)] == pytest.approx(TIMES, abs=1e-6)
    assert stamps[len(TIMES) :] == pytest.approx([2 * 86_400 + t for t in TIMES], abs=1e-6)


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (None, "no such file"),
        (b"", "empty file"),
        (b"time,lat,lon\n0,47.42,10.98\n" * 20, "no MAVLink messages"),
        (b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4, "no MAVLink messages"),
    ],
    ids=["missing", "empty", "csv", "png"],
)
def test_what_is_not_a_tlog_is_a_one_line_error(
    tmp_path: pathlib.Path, content: bytes | None, words: str
) -> None:
    path = tmp_path / "flight.tlog"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(TlogError) as err:
        list(read_tlog(path))
    message = str(err.value)
    assert message.startswith(f"{path}: ") and words in message
    assert "\n" not in message


def test_a_folder_is_not_a_tlog(tmp_path: pathlib.Path) -> None:
    with pytest.raises(TlogError, match="a directory, not a file"):
        list(read_tlog(tmp_path))


@pytest.mark.parametrize("name", ["flight.bin", "flight.log", "notes.yaml"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_bytes_by_any_name_are_one_line_and_nothing_more(
    tmp_path: pathlib.Path, capfd: pytest.CaptureFixture[str], name: str, seed: int
) -> None:
    # Not read as a dataflash log because of its name (which printed a "bad header" line per
    # byte), and no noise that happens to frame as an unknown message passes for a tlog.
    path = tmp_path / name
    path.write_bytes(np.random.default_rng(seed).bytes(3000))
    with pytest.raises(TlogError, match="no MAVLink messages"):
        list(read_tlog(path))
    assert capfd.readouterr().err == ""


# --- replay ---------------------------------------------------------------------------------


@dataclass
class FakeClock:
    """A monotonic clock that only moves when slept on (or when a send takes time)."""

    now: float = 5000.0
    sleeps: list[float] = field(default_factory=list)

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds > 0.0
        self.sleeps.append(seconds)
        self.now += seconds


@pytest.mark.parametrize("speed", [1.0, 4.0, 0.5])
def test_replay_sends_every_message_at_its_recorded_pace(
    tmp_path: pathlib.Path, speed: float
) -> None:
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    clock = FakeClock()
    sent: list[tuple[float, bytes]] = []
    start = clock.now
    n = replay(
        path,
        lambda raw: sent.append((clock.now - start, raw)),
        speed=speed,
        sleep=clock.sleep,
        clock=clock.clock,
    )
    assert n == len(TIMES)
    assert [raw for _, raw in sent] == [raw for _, raw, _ in stream]
    np.testing.assert_allclose([t for t, _ in sent], np.array(TIMES) / speed, atol=1e-6)
    assert sum(clock.sleeps) == pytest.approx(TIMES[-1] / speed, abs=1e-6)
    # Messages with the same stamp go out back to back: never a sleep of zero.
    assert len(clock.sleeps) == len(set(TIMES)) - 1


def test_a_slow_link_does_not_make_the_replay_drift(tmp_path: pathlib.Path) -> None:
    """When sending takes time, the next message waits less (or not at all): the schedule is
    kept from the replay's start, not from the previous message."""
    path = tmp_path / "flight.tlog"
    write(path, TIMES)
    clock = FakeClock()
    start = clock.now
    sent: list[float] = []

    def slow_send(raw: bytes) -> None:
        sent.append(clock.now - start)
        clock.now += 0.3  # a congested link

    replay(path, slow_send, sleep=clock.sleep, clock=clock.clock)
    due = np.array(TIMES)
    assert np.all(np.array(sent) >= due - 1e-6)
    # Late only while the backlog lasts; on time again after a pause in the log.
    assert sent[-1] == pytest.approx(TIMES[-1], abs=1e-6)
    assert sent[-2] == pytest.approx(TIMES[-2], abs=1e-6)


def test_a_corrupt_stamp_does_not_stall_the_replay(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "flight.tlog"
    stream = write(path, TIMES)
    data = bytearray(path.read_bytes())
    data[record_offsets(stream)[4] + 1] ^= 0x40  # that message now claims to be years late
    path.write_bytes(bytes(data))
    clock = FakeClock()
    n = replay(path, lambda raw: None, sleep=clock.sleep, clock=clock.clock)
    assert n >= len(TIMES) - 2
    assert sum(clock.sleeps) == pytest.approx(TIMES[-1], abs=1e-6)


def test_a_long_silence_in_the_log_is_replayed_short_and_said(
    tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture
) -> None:
    # Two sessions in one file, hours apart (within the corrupt-stamp bound an hour at a
    # time): a replay went silent for the whole of it.
    times = [0.0, 0.5, 1.0, 3000.0, 3000.5, 6000.0]
    path = tmp_path / "two.tlog"
    write(path, times)
    clock = FakeClock()
    with caplog.at_level(logging.WARNING):
        n = replay(path, lambda raw: None, sleep=clock.sleep, clock=clock.clock)
    assert n == len(times)
    assert sum(clock.sleeps) == pytest.approx(1.0 + 60.0 + 0.5 + 60.0, abs=1e-6)
    assert "2999 s with no message in the log, replayed as 60 s" in caplog.text


def test_a_replay_of_a_log_whose_stamps_never_advance_says_it_is_unpaced(
    tmp_path: pathlib.Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "flight.tlog"
    write(path, [0.0] * 150)
    clock = FakeClock()
    with caplog.at_level(logging.WARNING):
        assert replay(path, lambda raw: None, sleep=clock.sleep, clock=clock.clock) == 150
    assert [r.getMessage() for r in caplog.records] == [
        f"{path}: its 150 messages all bear one time: replayed unpaced"
    ]


def test_replay_of_a_bad_file_is_a_tlog_error(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "flight.tlog"
    path.write_bytes(b"")
    sent: list[bytes] = []
    with pytest.raises(TlogError, match="empty file"):
        replay(path, sent.append, sleep=FakeClock().sleep)
    assert sent == []


def test_what_comes_before_the_vehicles_clock_is_stamped_at_its_first_time(
    tmp_path: pathlib.Path,
) -> None:
    """ArduCopter's heartbeats, acknowledgements and parameters carry no time, and it sends
    nothing timed until asked for a stream: those first messages (and what the companion sent
    meanwhile) go into the log at the vehicle's first time, 55 s after its boot, not at 0 s
    followed by a jump."""
    path = tmp_path / "flight.tlog"
    tlog = TlogWriter(path, START_US)
    link = VehicleLink("udpin:127.0.0.1:0", tlog=tlog)
    vehicle = ScriptedVehicle.on(link)
    try:
        vehicle.heartbeat()
        vehicle.send(mavlink.MAVLink_param_value_message(b"GUID_TIMEOUT", 3.0, 9, 1400, 0))
        vehicle.deliver()
        link.heartbeat()
        link.flush()
        vehicle.time_s = 54.907
        vehicle.attitude()
        vehicle.deliver()
    finally:
        vehicle.close()
        link.close()
        tlog.close()
    logged = list(read_tlog(path))
    assert [m.msg.get_type() for m in logged] == [
        "HEARTBEAT",
        "PARAM_VALUE",
        "HEARTBEAT",
        "ATTITUDE",
    ]
    assert [m.timestamp_s - START_S for m in logged] == pytest.approx([54.907] * 4, abs=1e-6)


def test_a_log_of_a_vehicle_that_never_gave_its_clock_is_still_written(
    tmp_path: pathlib.Path,
) -> None:
    path = tmp_path / "flight.tlog"
    tlog = TlogWriter(path, START_US)
    link = VehicleLink("udpin:127.0.0.1:0", tlog=tlog)
    vehicle = ScriptedVehicle.on(link)
    try:
        vehicle.heartbeat()
        vehicle.deliver()
    finally:
        vehicle.close()
        link.close()
        tlog.close()
    assert [m.msg.get_type() for m in read_tlog(path)] == ["HEARTBEAT"]
