"""Telemetry logs (.tlog): record, read and replay.

A tlog is the format MAVProxy, QGroundControl and pymavlink read: for every MAVLink message,
an 8-byte big-endian timestamp in microseconds since the Unix epoch followed by the message's
bytes. Our timestamps are the flight's clock — the run's start time plus the vehicle's time —
so that a log of a run faster than real time replays at the pace the vehicle flew.
"""

import contextlib
import logging
import os
import pathlib
import re
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import CompanionError

log = logging.getLogger(__name__)

_STAMP = struct.Struct(">Q")
MAX_STAMP_JUMP_S = 3600.0
"""No flight pauses an hour between two messages: a stamp that jumps further is corrupt."""
UNPACED_AFTER = 100
"""A log of this many messages or more whose stamps never advance is said to be unpaced."""
REPLAY_MAX_GAP_S = 60.0
"""A replay waits at most this long (log time) between two messages: longer than any outage a
flight rides out (the companion gives the link up after 30 s), shorter than a break between two
sessions in one file."""


class TlogError(CompanionError):
    """A log file is missing, unreadable or not a tlog."""


class TlogWriter:
    """Appends messages to a tlog, flushing regularly so that a crash loses little.

    A log that cannot be written in flight (a full disk, a removed folder) never stops the
    flight: the first failure is kept in ``error``, logged once, and writing stops.
    """

    def __init__(self, path: pathlib.Path, start_unix_us: int) -> None:
        self.path = path
        self.start_unix_us = start_unix_us
        self._file: BinaryIO = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._pending = 0
        self.error: OSError | None = None

    def write(self, vehicle_time_us: int, raw: bytes) -> None:
        if self.error is not None:
            return
        try:
            self._file.write(_STAMP.pack(self.start_unix_us + vehicle_time_us) + raw)
            self._pending += 1
            if self._pending >= 500:
                self._file.flush()
                self._pending = 0
        except OSError as exc:
            self._failed(exc)

    def _failed(self, exc: OSError) -> None:
        self.error = exc
        log.error("the flight log %s cannot be written: %s; the flight goes on", self.path, exc)

    def close(self) -> None:
        if self._file.closed:
            return
        try:
            if self.error is None:
                self._file.flush()
                os.fsync(self._file.fileno())
        except OSError as exc:
            self._failed(exc)
        finally:
            with contextlib.suppress(OSError):
                self._file.close()


@dataclass(frozen=True)
class LoggedMessage:
    """One message of a tlog with its timestamp (Unix seconds)."""

    timestamp_s: float
    msg: mavlink.MAVLink_message


_MAGIC = re.compile(b"[\xfd\xfe]")
_HEADER_LEN = {0xFD: 10, 0xFE: 6}
"""Bytes of a MAVLink 2 and a MAVLink 1 frame before the payload (the magic included)."""


@dataclass
class _Damage:
    """What of a log is not as written: bytes that are no message (between messages, and
    after the last one), stamps that are corrupt, and stamps that run backwards."""

    size: int
    gaps: list[tuple[int, int]] = field(default_factory=list)
    end_of_messages: int = 0
    bad_stamps: list[int] = field(default_factory=list)
    """Index of each message whose stamp was corrupt (given its neighbour's)."""
    backwards: list[int] = field(default_factory=list)
    """Index of each message stamped before the one it follows."""

    def warn(self, path: pathlib.Path) -> None:
        if self.gaps:
            skipped = sum(n for _, n in self.gaps)
            log.warning(
                "%s: skipped %d bytes in %d places that are no MAVLink message (the first at "
                "byte %d): a damaged log",
                path,
                skipped,
                len(self.gaps),
                self.gaps[0][0],
            )
        tail = self.size - self.end_of_messages
        if tail > 0:
            log.warning(
                "%s: its last %d bytes are no whole message: cut short, or damaged?", path, tail
            )
        if self.bad_stamps:
            log.warning(
                "%s: %d messages had a corrupt timestamp (the first is message %d): each given "
                "the time of the message before it",
                path,
                len(self.bad_stamps),
                self.bad_stamps[0] + 1,
            )
        if self.backwards:
            log.warning(
                "%s: its time runs backwards %d times (the first at message %d): records "
                "repeated, or out of order?",
                path,
                len(self.backwards),
                self.backwards[0] + 1,
            )


def _frame_at(
    parser: mavlink.MAVLink, data: bytes, magic: int
) -> tuple[mavlink.MAVLink_message, int] | None:
    """The whole, valid message of the dialect whose frame starts at ``magic``, and the frame's
    length; None if there is none (its checksum fails, it runs past the end, another dialect).

    The CRC covers the dialect's own check byte for each message, so that noise, a message of
    another dialect or one cut in two fails it.
    """
    header = _HEADER_LEN.get(data[magic])
    if header is None or magic + header > len(data):
        return None
    length = header + data[magic + 1] + 2
    if data[magic] == 0xFD and data[magic + 2] & mavlink.MAVLINK_IFLAG_SIGNED:
        length += mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
    if magic + length > len(data):
        return None
    try:
        msg = parser.decode(bytearray(data[magic : magic + length]))
    except Exception:  # pymavlink raises more than MAVError on noise
        return None
    if isinstance(msg, mavlink.MAVLink_unknown):
        return None
    return msg, length


def _frames(data: bytes, damage: _Damage) -> Iterator[tuple[float, mavlink.MAVLink_message]]:
    """Each record of ``data`` that is a whole, valid message (:func:`_frame_at`), with its
    stamp: a record is an 8-byte stamp and a MAVLink frame. Past anything that fails, the next
    frame's magic is searched for byte by byte, so that damage costs the damaged bytes, not the
    rest of the log.
    """
    parser = mavlink.MAVLink(None)
    pos = 0
    while True:
        found = _MAGIC.search(data, pos + 8)
        if found is None:
            return
        magic = found.start()
        start = magic - 8
        frame = _frame_at(parser, data, magic)
        if frame is None:
            pos = start + 1
            continue
        msg, length = frame
        if start > damage.end_of_messages:
            damage.gaps.append((damage.end_of_messages, start - damage.end_of_messages))
        damage.end_of_messages = pos = magic + length
        yield _STAMP.unpack_from(data, start)[0] * 1.0e-6, msg


def _raw_capture(data: bytes) -> bool:
    """Whether ``data`` is MAVLink frames back to back with no stamps (what pymavlink writes
    for a connection opened to write, or a capture of the bytes): a tlog begins with a stamp,
    whose first byte is 0 until the year 4253."""
    parser = mavlink.MAVLink(None)
    first = _frame_at(parser, data, 0) if data[0] in _HEADER_LEN else None
    if first is None:
        return False
    end = first[1]
    return end == len(data) or (
        data[end] in _HEADER_LEN and _frame_at(parser, data, end) is not None
    )


def _contents(path: pathlib.Path) -> bytes:
    if not path.is_file():
        why = "a directory, not a file" if path.is_dir() else "not a regular file"
        raise TlogError(f"{path}: {why if path.exists() else 'no such file'}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise TlogError(f"{path}: cannot open: {exc.strerror or exc}") from None
    if not data:
        raise TlogError(f"{path}: empty file")
    if _raw_capture(data):
        raise TlogError(
            f"{path}: MAVLink messages with no timestamps (a raw capture), not a tlog: record "
            "one with MAVProxy (--logfile) or QGroundControl's telemetry log"
        )
    return data


def _plausible(t: float, *neighbours: float | None) -> bool:
    return any(n is not None and abs(t - n) <= MAX_STAMP_JUMP_S for n in neighbours)


def read_tlog(path: pathlib.Path) -> Iterator[LoggedMessage]:
    """Every whole, valid message of a tlog, in order.

    What is no message (a damaged record, noise, a log cut in the middle of one) is skipped.
    A stamp far from both the message's neighbours' (a flipped high bit: kept, it would make a
    replay sleep for years) is corrupt, and the message gets its predecessor's time instead
    (the first message, its successor's); a real jump, a log appended to later, is near the
    next message's. All of it is said in one warning each, at the end.
    """
    data = _contents(path)
    damage = _Damage(len(data))
    frames = _frames(data, damage)
    count = 0
    previous: float | None = None
    item = next(frames, None)
    while item is not None:
        t, msg = item
        following = next(frames, None)
        after = following[0] if following is not None else None
        neighbour = previous if previous is not None else after
        if neighbour is not None and not _plausible(t, previous, after):
            damage.bad_stamps.append(count)
            t = neighbour
        elif previous is not None and t < previous:
            damage.backwards.append(count)
        previous = t
        count += 1
        msg._timestamp = t
        yield LoggedMessage(t, msg)
        item = following
    if count == 0:
        raise TlogError(f"{path}: no MAVLink messages (is it a .tlog?)")
    damage.warn(path)


def replay(
    path: pathlib.Path,
    send: Callable[[bytes], None],
    speed: float = 1.0,
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Re-send a tlog's messages at ``speed`` × their recorded pace; returns how many.

    A silence in the log longer than :data:`REPLAY_MAX_GAP_S` (a link down, two sessions in
    one file) is replayed as that long, and said so, not slept through."""
    first_stamp: float | None = None
    previous = 0.0
    skipped = 0.0
    wall0 = clock()
    sent = 0
    for item in read_tlog(path):
        if first_stamp is None:
            first_stamp = previous = item.timestamp_s
        gap = item.timestamp_s - previous
        if gap > REPLAY_MAX_GAP_S:
            skipped += gap - REPLAY_MAX_GAP_S
            log.warning("%s: %.0f s with no message in the log, replayed as %g s", path, gap,
                        REPLAY_MAX_GAP_S)  # fmt: skip
        previous = item.timestamp_s
        due = wall0 + (item.timestamp_s - first_stamp - skipped) / speed
        delay = due - clock()
        if delay > 0:
            sleep(delay)
        raw = item.msg.get_msgbuf()
        send(bytes(raw))
        sent += 1
    if sent >= UNPACED_AFTER and first_stamp is not None and previous - first_stamp < 1e-3:
        log.warning("%s: its %d messages all bear one time: replayed unpaced", path, sent)
    return sent
