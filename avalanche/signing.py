"""MAVLink 2 message signing: the shared key, read from a file as ground stations derive it.

MAVProxy (``signing setup PASSPHRASE``) and QGroundControl turn a passphrase into the 32-byte
secret key with SHA-256; the key file holds that passphrase (its first line). Signing
timestamps are protocol metadata, not simulation state: they count 10 µs units since
2015-01-01 on the wall clock, as the protocol requires for replay protection.
"""

import hashlib
import pathlib
import time

from avalanche.errors import ConfigError

EPOCH_2015 = 1420070400
"""The MAVLink signing epoch, Unix seconds."""
RADIO_STATUS = 109
"""The one message ArduPilot accepts unsigned when signing is on (radios inject it)."""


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
