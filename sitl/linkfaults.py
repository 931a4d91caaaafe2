"""A radio link's faults, in simulation time: loss, latency with jitter, an outage, duplicates.

``python -m sitl --link-loss P --link-latency S --link-outage T0:DUR --link-duplicate P``
(and ``companion sim``, which passes them on) put these between the vehicle and every one of
its links, both ways:

- **loss**: each datagram is dropped with probability P;
- **latency**: each datagram is delivered S seconds later, ± S/2 (uniform jitter), never
  before one sent earlier in the same direction (a radio link keeps its order);
- **outage**: every datagram sent in the simulation-time window [T0, T0 + DUR) is dropped;
- **duplicate**: each datagram delivered is delivered twice with probability P (the copy
  draws its own latency).

Everything is decided on the simulation clock with draws from a seeded generator, so a
lockstep run (``--lockstep``) with faults is as reproducible as one without. In lockstep the
TIMESYNC frames that pace the two programs are the simulation's clock, not radio traffic:
they pass untouched (split out of their datagram by their MAVLink header, never parsed here).
"""

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from avalanche.errors import AvalancheError

JITTER = 0.5
"""The latency's spread: a delay of S is drawn uniformly in S · [1 − JITTER, 1 + JITTER]."""
MAX_LATENCY_S = 10.0
MAX_OUTAGE_S = 3600.0
TIMESYNC_ID = 111
_V2_MAGIC, _V1_MAGIC = 0xFD, 0xFE


class LinkFaultError(AvalancheError):
    """A fault option out of its range: one line naming the option."""


@dataclass(frozen=True)
class LinkFaults:
    """What the link does to the datagrams it carries (the default: nothing)."""

    loss: float = 0.0
    latency_s: float = 0.0
    outage: tuple[float, float] | None = None
    """(start, duration), simulation seconds."""
    duplicate: float = 0.0

    def __post_init__(self) -> None:
        for name, p in (("--link-loss", self.loss), ("--link-duplicate", self.duplicate)):
            if not 0.0 <= p < 1.0:
                raise LinkFaultError(f"{name}: {p!r} is not a probability in [0, 1)")
        if not 0.0 <= self.latency_s <= MAX_LATENCY_S:
            raise LinkFaultError(
                f"--link-latency: {self.latency_s!r} s outside 0..{MAX_LATENCY_S:g} s"
            )
        if self.outage is not None:
            start, duration = self.outage
            if not (0.0 <= start < 1e6 and 0.0 < duration <= MAX_OUTAGE_S):
                raise LinkFaultError(
                    f"--link-outage: {start!r}:{duration!r} is not T0:DUR with T0 >= 0 s "
                    f"and 0 < DUR <= {MAX_OUTAGE_S:g} s"
                )

    @property
    def active(self) -> bool:
        return bool(self.loss or self.latency_s or self.outage or self.duplicate)

    def in_outage(self, t_s: float) -> bool:
        if self.outage is None:
            return False
        start, duration = self.outage
        return start <= t_s < start + duration

    def __str__(self) -> str:
        parts = []
        if self.loss:
            parts.append(f"loss {self.loss:g}")
        if self.latency_s:
            parts.append(f"latency {self.latency_s:g} s")
        if self.outage:
            parts.append(f"outage {self.outage[0]:g}+{self.outage[1]:g} s")
        if self.duplicate:
            parts.append(f"duplicate {self.duplicate:g}")
        return ", ".join(parts) or "none"


def parse_outage(text: str) -> tuple[float, float]:
    """``T0:DUR`` in simulation seconds."""
    start_text, sep, duration_text = text.partition(":")
    try:
        if not sep:
            raise ValueError
        start, duration = float(start_text), float(duration_text)
    except ValueError:
        raise LinkFaultError(f"--link-outage: {text[:40]!r} is not T0:DUR (seconds)") from None
    if not (math.isfinite(start) and math.isfinite(duration)):
        raise LinkFaultError(f"--link-outage: {text[:40]!r} is not finite")
    return start, duration


class FaultyChannel:
    """One direction of one link: takes what is sent, gives back what is delivered, when."""

    def __init__(self, faults: LinkFaults, rng: np.random.Generator) -> None:
        self.faults = faults
        self.rng = rng
        self._queue: deque[tuple[float, bytes]] = deque()
        self._last_due_s = -math.inf
        self.sent = 0
        self.lost = 0
        self.duplicated = 0

    def put(self, now_s: float, data: bytes) -> None:
        f = self.faults
        self.sent += 1
        if f.in_outage(now_s) or (f.loss and self.rng.random() < f.loss):
            self.lost += 1
            return
        copies = 1
        if f.duplicate and self.rng.random() < f.duplicate:
            copies = 2
            self.duplicated += 1
        for _ in range(copies):
            due = now_s
            if f.latency_s:
                delay = f.latency_s * (1.0 + JITTER * (2.0 * self.rng.random() - 1.0))
                due = max(self._last_due_s, now_s + delay)
            self._last_due_s = due
            self._queue.append((due, data))

    def due(self, now_s: float) -> list[bytes]:
        """What is delivered by ``now_s``, in order."""
        out = []
        q = self._queue
        while q and q[0][0] <= now_s:
            out.append(q.popleft()[1])
        return out


def split_timesync(data: bytes) -> tuple[bytes, bytes]:
    """(the TIMESYNC frames, the rest) of a datagram, by walking MAVLink frame headers.

    A datagram that is not whole MAVLink frames is all "rest": the faults take it as it is.
    """
    sync, rest = bytearray(), bytearray()
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == _V2_MAGIC and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            msg_id = int.from_bytes(data[i + 7 : i + 10], "little")
        elif magic == _V1_MAGIC and i + 6 <= n:
            size = 8 + data[i + 1]
            msg_id = data[i + 5]
        else:
            return b"", data
        if i + size > n:
            return b"", data
        (sync if msg_id == TIMESYNC_ID else rest).extend(data[i : i + size])
        i += size
    return bytes(sync), bytes(rest)


@dataclass
class FaultStats:
    sent: int = 0
    lost: int = 0
    duplicated: int = 0

    def add(self, channel: FaultyChannel) -> None:
        self.sent += channel.sent
        self.lost += channel.lost
        self.duplicated += channel.duplicated


NO_FAULTS = LinkFaults()
