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
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import BinaryIO

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.errors import CompanionError

log = logging.getLogger(__name__)

_STAMP = struct.Struct(">Q")
MAX_STAMP_JUMP_S = 3600.0
"""No flight pauses an hour between two messages: a stamp that jumps further is corrupt."""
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


def read_tlog(path: pathlib.Path) -> Iterator[LoggedMessage]:
    """Every parseable message of a tlog, in order; corrupt records are skipped."""
    if not path.is_file():
        why = "a directory, not a file" if path.is_dir() else "not a regular file"
        raise TlogError(f"{path}: {why if path.exists() else 'no such file'}")
    size = path.stat().st_size
    if size == 0:
        raise TlogError(f"{path}: empty file")
    try:
        # The tlog reader itself: mavutil.mavlink_connection() would choose by the name, reading
        # a *.bin as a dataflash log, a *.log as a text log, and executing a file under a
        # "/bin/" folder.
        mavutil.set_dialect("ardupilotmega")
        conn = mavutil.mavmmaplog(str(path))
    except OSError as exc:
        raise TlogError(f"{path}: cannot open: {exc.strerror or exc}") from None
    except Exception:  # its index of the file failed: no MAVLink framing in it
        raise TlogError(f"{path}: no MAVLink messages (is it a .tlog?)") from None
    count = 0
    last_good: float | None = None
    last_seen: float | None = None
    try:
        while True:
            try:
                m = conn.recv_msg()
            except Exception as exc:
                log.warning("%s: stopped at a corrupt record: %s", path, exc)
                break
            if m is None:
                break
            if m.get_type() == "BAD_DATA" or m.get_type().startswith("UNKNOWN_"):
                continue  # no message of this dialect: noise that happened to frame
            t = float(getattr(m, "_timestamp", 0.0))
            # A stamp far from both the last kept one and the one just before is corrupt (a
            # flipped high bit): kept, it would make a replay sleep for years. A real jump
            # (a log appended to later) costs one message: the next is near this one.
            plausible = last_good is None or any(
                prev is not None and abs(t - prev) <= MAX_STAMP_JUMP_S
                for prev in (last_good, last_seen)
            )
            last_seen = t
            if not plausible:
                log.warning("%s: skipped a message with a corrupt timestamp (%.0f)", path, t)
                continue
            last_good = t
            count += 1
            yield LoggedMessage(t, m)
    finally:
        conn.close()
    if count == 0:
        raise TlogError(f"{path}: no MAVLink messages (is it a .tlog?)")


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
    return sent
