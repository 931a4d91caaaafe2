"""MAVLink 2 message signing: the shared key, read from a file as ground stations derive it.

MAVProxy (``signing setup PASSPHRASE``) and QGroundControl turn a passphrase into the 32-byte
secret key with SHA-256; the key file holds that passphrase (its first line). Signing
timestamps are protocol metadata, not simulation state: they count 10 µs units since
2015-01-01 on the wall clock, as the protocol requires for replay protection.
"""

import hashlib
import hmac
import pathlib
import struct
import time
from typing import Any, Protocol

from avalanche.errors import ConfigError

EPOCH_2015 = 1420070400
"""The MAVLink signing epoch, Unix seconds."""
RADIO_STATUS = 109
"""The one message ArduPilot accepts unsigned when signing is on (radios inject it)."""
NEW_STREAM_WINDOW = 6_000_000
"""A stream not heard before is accepted up to a minute behind our clock (10 µs units), as
MAVLink's C library and pymavlink do."""
_STAMP = struct.Struct("<IH")


def load_key(path: pathlib.Path, field: str = "--sign-key") -> bytes:
    """The 32-byte secret key from a passphrase file; a missing or empty file is an error."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(field, f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(field, f"{path}: cannot read it: {exc}") from None
    lines = text.splitlines()
    passphrase = lines[0].strip() if lines else ""
    if not passphrase:
        raise ConfigError(field, f"{path}: empty: the first line is the signing passphrase")
    return hashlib.sha256(passphrase.encode()).digest()


def initial_timestamp() -> int:
    """A signing timestamp for a new stream: now, in 10 µs units since 2015."""
    return int((max(time.time(), EPOCH_2015) - EPOCH_2015) * 100_000)


class _Signed(Protocol):
    """A pymavlink ``MAVLink`` object, as far as signing goes."""

    signing: Any

    def check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool: ...


class StreamGuard:
    """Replay protection shared by every link of one program, checked as MAVLink's C library
    checks it.

    pymavlink (2.4) keeps it otherwise, with two holes that :meth:`install` closes on each of
    its parsers:

    - ``MAVLink.check_signature`` records a stream's timestamp *before* it checks the
      signature: one forged frame with a far-future timestamp and any signature locks the
      real sender out for good ("old timestamp");
    - each ``MAVLink`` object keeps its own table of streams, so a signed frame captured on
      one link is new, and accepted, on another.

    Here a stream (link id, system, component) has one timestamp for the whole program, like
    ArduPilot's single ``mavlink_signing_streams``, and it moves only when a frame's
    signature has been verified.
    """

    def __init__(self, key: bytes) -> None:
        self.key = key
        self.streams: dict[tuple[int, int, int], int] = {}
        self.timestamp = initial_timestamp()
        """The newest verified timestamp, or our own clock if later (10 µs units)."""
        self.refused = 0

    def install(self, mav: _Signed, *, allow_unsigned: Any = None) -> None:
        """Check ``mav``'s incoming signatures here (and sign with the key)."""
        mav.signing.secret_key = self.key
        mav.signing.timestamp = max(mav.signing.timestamp, self.timestamp)
        if allow_unsigned is not None:
            mav.signing.allow_unsigned_callback = allow_unsigned

        def check(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
            ok = self.check(msgbuf, src_system, src_component)
            if ok:
                # What we next send with is no older than what we heard (as pymavlink does).
                mav.signing.timestamp = max(mav.signing.timestamp, self.timestamp)
            return ok

        # An instance attribute: pymavlink's decode() calls self.check_signature(...).
        mav.check_signature = check  # type: ignore[method-assign]

    def check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """A signed frame is accepted if its signature is ours and its timestamp is new."""
        link_id = msgbuf[-13]
        low, high = _STAMP.unpack(bytes(msgbuf[-12:-6]))
        stamp = low + (high << 32)
        stream = (link_id, src_system, src_component)
        last = self.streams.get(stream)
        self.timestamp = max(self.timestamp, initial_timestamp())
        fresh = stamp > last if last is not None else stamp + NEW_STREAM_WINDOW >= self.timestamp
        digest = hashlib.sha256(self.key + bytes(msgbuf[:-6])).digest()[:6]
        if not fresh or not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            self.refused += 1
            return False
        self.streams[stream] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return True
