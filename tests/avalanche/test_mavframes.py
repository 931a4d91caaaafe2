"""``parse_datagram`` gives what pymavlink's own parser gives, message for message.

The reference is pymavlink itself: a clean robust parser per datagram and ``parse_buffer``, as
both programs read datagrams before. Every message type of the dialect is packed with random
values (strings with NULs, NaNs, arrays, payloads that MAVLink 2 trims), then read back in
datagrams with junk, damage and partial frames in them.
"""

import math
import random
import struct
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche.mavframes import encode_frame, parse_datagram
from avalanche.udplink import reset_parser

INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}


def parser(key: bytes | None = None) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = 0
        mav.signing.timestamp = 1
    return mav


def value(rng: random.Random, ftype: str) -> Any:
    if ftype in ("float", "double"):
        pick = rng.random()
        if pick < 0.05:
            return math.nan
        if pick < 0.1:
            return 0.0
        return rng.uniform(-1e6, 1e6)
    if ftype == "char":
        return rng.choice([b"", b"a", b"hello", bytes([rng.randrange(1, 256)])])
    lo, hi = INT_RANGES[ftype]
    return rng.choice([0, lo, hi, rng.randint(lo, hi)])


def random_message(rng: random.Random, msgtype: type) -> mavlink.MAVLink_message:
    return msgtype(*random_args(rng, msgtype))


def random_args(rng: random.Random, msgtype: type) -> list[Any]:
    args: list[Any] = []
    for name, ftype in zip(msgtype.fieldnames, msgtype.fieldtypes, strict=True):  # type: ignore[attr-defined]
        wire = msgtype.ordered_fieldnames.index(name)  # type: ignore[attr-defined]
        length = msgtype.array_lengths[wire]  # type: ignore[attr-defined]
        if ftype == "char" and length:
            args.append(bytes(rng.randrange(0, 128) for _ in range(rng.randrange(length + 1))))
        elif length:
            args.append([value(rng, ftype) for _ in range(length)])
        else:
            args.append(value(rng, ftype))
    if msgtype.fieldtypes and rng.random() < 0.3:  # type: ignore[attr-defined]
        args = [zero(a) for a in args]  # all zeros: MAVLink 2 trims the payload to one byte
    return args


def zero(a: Any) -> Any:
    if isinstance(a, list):
        return [zero(x) for x in a]
    if isinstance(a, bytes):
        return b""
    return type(a)(0)


def frames(rng: random.Random, mav: mavlink.MAVLink) -> Iterator[bytes]:
    """One frame of every message type, in MAVLink 2, and every tenth in MAVLink 1 too."""
    for i, msgtype in enumerate(sorted(mavlink.mavlink_map.values(), key=lambda t: t.id)):
        msg = random_message(rng, msgtype)
        yield msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        if i % 10 == 0 and msgtype.id < 256:
            yield msg.pack(mav, force_mavlink1=True)


def damaged(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    if len(b) < 3:
        return frame
    kind = rng.randrange(6)
    if kind == 0:
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)  # a bit flipped anywhere
    elif kind == 1:
        b[-1] ^= 0xFF  # the CRC
    elif kind == 2 and b[0] == mavlink.PROTOCOL_MARKER_V2:
        b[2] |= 0x02  # an incompatibility flag no one knows
    elif kind == 3 and b[0] == mavlink.PROTOCOL_MARKER_V2:
        b[7:10] = b"\xff\xff\xff"  # an unknown message id
    elif kind == 4:
        b[1] = (b[1] + rng.choice([-1, 1])) % 256  # a wrong length
    else:
        b = b[: rng.randrange(len(b))]  # cut short
    return bytes(b)


def datagrams(rng: random.Random, pool: list[bytes]) -> Iterator[bytes]:
    for _ in range(3000):
        parts = [rng.choice(pool) for _ in range(rng.randrange(1, 6))]
        if rng.random() < 0.3:
            k = rng.randrange(len(parts))
            parts[k] = damaged(rng, parts[k])
        if rng.random() < 0.15:
            parts.insert(rng.randrange(len(parts) + 1), junk(rng))
        yield b"".join(parts)
    for _ in range(2000):
        yield junk(rng, with_markers=True)


def junk(rng: random.Random, with_markers: bool = False) -> bytes:
    out = bytearray(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
    if with_markers:
        for _ in range(rng.randrange(4)):
            out[rng.randrange(len(out))] = rng.choice([0xFD, 0xFE])
    return bytes(out)


def reference(mav: mavlink.MAVLink, data: bytes) -> tuple[list[mavlink.MAVLink_message], int]:
    reset_parser(mav)
    msgs = mav.parse_buffer(bytearray(data)) or []
    return msgs, mav.buf_len()


def outcome(mav: mavlink.MAVLink, data: bytes, fast: bool) -> Any:
    try:
        msgs, left = parse_datagram(mav, data) if fast else reference(mav, data)
    except Exception as exc:  # the same failure is what is compared
        return ("raised", type(exc).__name__, str(exc))
    return [described(m) for m in msgs], left


def described(m: mavlink.MAVLink_message) -> tuple[Any, ...]:
    if m.get_type() == "BAD_DATA":
        return ("BAD_DATA", bytes(m.data), m.reason)
    h = m.get_header()
    return (
        type(m).__name__,
        # Every attribute, the raw strings too; NaN == NaN by its text.
        repr(sorted((k, v) for k, v in vars(m).items() if k != "_header")),
        bytes(m.get_msgbuf()),
        bytes(m.get_payload() or b""),
        m.get_crc(),
        m.get_signed(),
        getattr(m, "_link_id", None),
        (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent),
    )


def counters(mav: mavlink.MAVLink) -> tuple[int, ...]:
    return (
        mav.total_bytes_received,
        mav.total_packets_received,
        mav.total_receive_errors,
        mav.signing.sig_count,
        mav.signing.goodsig_count,
        mav.signing.badsig_count,
    )


def compare(pool: list[bytes], seed: int, key: bytes | None = None) -> int:
    rng = random.Random(seed)
    ref, fast = parser(key), parser(key)
    n = 0
    for data in [*pool, *datagrams(rng, pool)]:
        want = outcome(ref, data, fast=False)
        got = outcome(fast, data, fast=True)
        assert got == want, data.hex()
        assert counters(fast) == counters(ref)
        n += 1 if want[0] != "raised" else 0
    return n


def test_every_message_type_reads_as_pymavlink_reads_it() -> None:
    pool = list(frames(random.Random(1), parser()))
    assert len(pool) > len(mavlink.mavlink_map)
    assert compare(pool, seed=2) > 4000


def test_junk_damage_and_partial_frames_read_as_pymavlink_reads_them() -> None:
    rng = random.Random(3)
    pool = list(frames(rng, parser()))
    pool += [damaged(rng, f) for f in pool]
    assert compare(pool, seed=4) > 4000


@pytest.mark.parametrize("receiver_key", [None, b"k" * 32, b"x" * 32])
def test_signed_frames_go_through_pymavlinks_signature_check(receiver_key: bytes | None) -> None:
    """Signed by the right key, by another and not at all, to a parser with or without one."""
    signer = parser(b"k" * 32)
    signer.signing.sign_outgoing = True
    rng = random.Random(5)
    pool = list(frames(rng, signer))[:200] + list(frames(rng, parser()))[:200]
    compare(pool, seed=6, key=receiver_key)


def test_a_partial_frame_at_the_end_is_counted_not_read() -> None:
    mav = parser()
    whole = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    msgs, left = parse_datagram(parser(), whole + whole[:7])
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert left == 7


def packed(m: mavlink.MAVLink_message) -> tuple[Any, ...]:
    h = m.get_header()
    return (
        bytes(m.get_msgbuf()),
        type(m.get_msgbuf()).__name__,
        bytes(m.get_payload() or b""),
        m.get_crc(),
        (h.msgId, h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent),
    )


@pytest.mark.parametrize("signed", [False, True])
def test_every_message_type_packs_as_pymavlink_packs_it(signed: bool) -> None:
    rng = random.Random(7)
    ours, theirs = parser(), parser()
    for mav in (ours, theirs):
        mav.srcSystem, mav.srcComponent = 42, 191
        mav.signing.sign_outgoing = signed
        if signed:
            mav.signing.secret_key = b"k" * 32
    for msgtype in sorted(mavlink.mavlink_map.values(), key=lambda t: t.id):
        for _ in range(3):
            args = random_args(rng, msgtype)
            a, b = msgtype(*args), msgtype(*args)
            got, want = encode_frame(a, ours), b.pack(theirs)
            assert got == want, msgtype.msgname
            assert type(got) is type(want)
            assert packed(a) == packed(b)
            assert ours.signing.timestamp == theirs.signing.timestamp
            for mav in (ours, theirs):
                mav.seq = (mav.seq + 1) % 256


def test_an_error_pymavlink_raises_leaves_the_same_counters() -> None:
    """A signing callback that raises (neither program has one) after a datagram's first
    messages: the same exception, and the packets before it counted as pymavlink counts them."""

    def refuse(mav: mavlink.MAVLink, msg_id: int) -> bool:
        raise RuntimeError("callback failed")

    rng = random.Random(8)
    ref, fast = parser(b"k" * 32), parser(b"k" * 32)
    for mav in (ref, fast):
        mav.signing.allow_unsigned_callback = refuse
    beat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(parser())
    for data in [b"junk" + beat, beat, *(junk(rng) + beat for _ in range(50))]:
        assert outcome(fast, data, fast=True) == outcome(ref, data, fast=False)
        assert counters(fast) == counters(ref)


def test_a_header_that_cannot_be_packed_fails_as_pymavlinks_does() -> None:
    """A sequence number out of range: the same error, the message left as pymavlink leaves it."""
    ours, theirs = parser(), parser()
    ours.seq = theirs.seq = 256
    a, b = (mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3) for _ in range(2))
    with pytest.raises(struct.error) as got:
        encode_frame(a, ours)
    with pytest.raises(struct.error) as want:
        b.pack(theirs)
    assert str(got.value) == str(want.value)
    assert bytes(a.get_payload()) == bytes(b.get_payload())
    assert vars(a.get_header()) == vars(b.get_header())
    assert a.get_msgbuf() == b.get_msgbuf()
