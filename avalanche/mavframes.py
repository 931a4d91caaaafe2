"""The MAVLink messages in one UDP datagram, decoded without pymavlink's per-byte parser.

A datagram is whole: it holds complete frames, and a frame never continues in the next one.
pymavlink's ``parse_buffer`` is written for a byte stream: it appends the bytes to a buffer,
then finds each frame with a state machine whose every step is a method call. For a datagram
that is most of the cost of reading a message (about 60,000 messages a mission, each way).

:func:`parse_datagram` gives the very messages ``parse_buffer`` gives on a clean parser with
robust parsing (junk before a frame as BAD_DATA "Bad prefix", a frame that fails to decode as
BAD_DATA with pymavlink's reason, a partial frame at the end left out), and keeps the parser's
counters as it would. :func:`decode_frame` decodes a MAVLink 2 frame the way
``MAVLink.decode`` does, from the same generated tables (unpacker, field order, CRC extra),
with the per-type work (the field order, which fields are strings) done once per type. A
MAVLink 1 frame, a signed one and any parser that checks signatures go to pymavlink's own
``decode``, which checks them. ``tests/avalanche/test_mavframes.py`` holds both to pymavlink's
results, message by message, for every message type of the dialect.
"""

import operator
import re
import struct
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink

V1 = mavlink.PROTOCOL_MARKER_V1
V2 = mavlink.PROTOCOL_MARKER_V2
MARKERS = (V1, V2)
SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN
V2_HEADER = 10
V1_HEADER = 6
CRC_LEN = 2

_Fields = Callable[[tuple[Any, ...]], Sequence[Any]]
"""A message type's unpacked payload to its constructor's arguments, in field order."""


def parse_datagram(
    mav: mavlink.MAVLink, data: bytes | bytearray
) -> tuple[list[mavlink.MAVLink_message], int]:
    """Every message in ``data``, as ``reset_parser(mav); mav.parse_buffer(data)`` returns them,
    and how many bytes at its end are the start of a frame that the datagram does not finish.

    ``mav`` must parse robustly (``robust_parsing``), as both programs' parsers do, and have no
    callback. An error that pymavlink raises (rather than reporting as BAD_DATA) is raised here
    too, and the datagram's messages with it.
    """
    assert mav.robust_parsing and mav.callback is None
    mav.total_bytes_received += len(data)
    out: list[mavlink.MAVLink_message] = []
    view = memoryview(data)  # a frame's bytes copied once, into its own bytearray
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic not in MARKERS:
            j = i + 1
            while j < n and data[j] not in MARKERS:
                j += 1
            out.append(mavlink.MAVLink_bad_data(bytearray(view[i:j]), "Bad prefix"))
            mav.total_receive_errors += 1
            mav.total_packets_received += 1
            i = j
            continue
        if n - i < 3:
            break  # too short for a frame's length: a partial frame
        flags = data[i + 2]
        size = data[i + 1] + CRC_LEN
        if magic == V2:
            size += V2_HEADER + (SIGNATURE_LEN if flags & SIGNED else 0)
        else:
            size += V1_HEADER
        if n - i < size:
            break  # a partial frame: the datagram ends inside it
        frame = bytearray(view[i : i + size])
        i += size
        try:
            if magic == V2 and flags & ~SIGNED:
                raise mavlink.MAVError(
                    f"invalid incompat_flags 0x{flags:x} 0x{magic:x} {V2_HEADER + CRC_LEN}"
                )
            m = decode_frame(mav, frame)
        except mavlink.MAVError as reason:
            m = mavlink.MAVLink_bad_data(frame, reason.message)
            mav.total_receive_errors += 1
        out.append(m)
        mav.total_packets_received += 1  # as each comes: pymavlink may raise at the next
    return out, n - i


def decode_frame(mav: mavlink.MAVLink, msgbuf: bytearray) -> mavlink.MAVLink_message:
    """One whole frame decoded, as ``mav.decode(msgbuf)`` decodes it."""
    if msgbuf[0] != V2 or msgbuf[2] & SIGNED or mav.signing.secret_key is not None:
        return mav.decode(msgbuf)
    (_, mlen, incompat, compat, seq, sysid, compid, id_low, id_high) = _V2_HEADER.unpack_from(
        msgbuf
    )
    msg_id = id_low | (id_high << 16)
    if mlen != len(msgbuf) - (V2_HEADER + CRC_LEN):
        return mav.decode(msgbuf)  # pymavlink's own message for it
    plan = _PLANS.get(msg_id) or _plan_of(msg_id)
    if plan is None:
        return mavlink.MAVLink_unknown(msg_id, msgbuf)
    msgtype, unpacker, size, extra, fields = plan
    crc = msgbuf[-2] | (msgbuf[-1] << 8)
    expected = _crc(memoryview(msgbuf)[1:-CRC_LEN], extra)
    if crc != expected and not mavlink.MAVLINK_IGNORE_CRC:
        raise mavlink.MAVError(
            f"invalid MAVLink CRC in msgID {msg_id} 0x{crc:04x} should be 0x{expected:04x}"
        )
    try:
        if mlen >= size:
            t = unpacker.unpack_from(msgbuf, V2_HEADER)
        else:  # MAVLink 2 trims a payload's trailing zeros
            t = unpacker.unpack(bytes(msgbuf[V2_HEADER:-CRC_LEN]) + bytes(size - mlen))
    except Exception:
        return mav.decode(msgbuf)  # pymavlink's own message for it
    try:
        m = msgtype(*fields(t))
    except Exception as exc:
        raise mavlink.MAVError(
            f"Unable to instantiate MAVLink message of type {msgtype} : {exc}"
        ) from None
    m._signed = False
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:-CRC_LEN]  # sic: pymavlink's slice, kept for the same bytes
    m._crc = crc
    m._header = mavlink.MAVLink_header(msg_id, incompat, compat, mlen, seq, sysid, compid)
    return m


def encode_frame(msg: mavlink.MAVLink_message, mav: mavlink.MAVLink) -> bytes:
    """``msg.pack(mav)``: the same frame, and the same ``_payload``, ``_header``, ``_msgbuf`` and
    ``_crc`` left on the message. A signing encoder goes to pymavlink's own ``pack``."""
    if mav.signing.sign_outgoing:
        return bytes(msg.pack(mav))
    msgtype = type(msg)
    values = _VALUES.get(msgtype) or _values_of(msgtype)
    payload = msgtype.unpacker.pack(*values(msg))
    payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 trims trailing zeros, not all
    msg_id: int = msgtype.id
    seq, sysid, compid = mav.seq, mav.srcSystem, mav.srcComponent
    # Set before the header is packed, as pymavlink does (a seq of 256 raises there).
    msg._payload = payload
    msg._header = mavlink.MAVLink_header(msg_id, 0, 0, len(payload), seq, sysid, compid)
    header = _V2_HEADER.pack(
        V2, len(payload), 0, 0, seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16
    )
    crc = _crc(memoryview(header[1:] + payload), _EXTRA[msgtype.crc_extra])
    frame = header + payload + _CRC.pack(crc)
    msg._msgbuf = bytearray(frame)
    msg._crc = crc
    return frame


_VALUES: dict[type, Callable[[mavlink.MAVLink_message], list[Any]]] = {}


def _values_of(msgtype: type) -> Callable[[mavlink.MAVLink_message], list[Any]]:
    """What a type's ``pack`` hands its unpacker, in wire order: each field, a string's raw
    bytes (``_name_raw``), an array's items one by one."""
    names: list[str] = msgtype.fieldnames  # type: ignore[attr-defined]
    types: list[str] = msgtype.fieldtypes  # type: ignore[attr-defined]
    lengths: list[int] = msgtype.array_lengths  # type: ignore[attr-defined]
    plan: list[tuple[str, int]] = []  # (attribute, 0 for one value or the array's length)
    for name, length in zip(msgtype.ordered_fieldnames, lengths, strict=True):  # type: ignore[attr-defined]
        if types[names.index(name)] == "char":
            plan.append((f"_{name}_raw", 0))
        else:
            plan.append((name, length))

    def values(msg: mavlink.MAVLink_message) -> list[Any]:
        out: list[Any] = []
        for attr, length in plan:
            v = getattr(msg, attr)
            if length:
                out.extend(v[i] for i in range(length))
            else:
                out.append(v)
        return out

    _VALUES[msgtype] = values
    return values


_V2_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_EXTRA = [bytes([i]) for i in range(256)]


def _crc_python(data: memoryview, extra: bytes) -> int:
    """The frame's CRC-16/MCRF4XX with the type's CRC extra (its byte), as pymavlink's
    ``x25crc`` computes it."""
    crc = mavlink.x25crc(bytes(data))
    crc.accumulate(extra)
    return int(crc.crc)


def _crc_fast(data: memoryview, extra: bytes) -> int:
    """The same with fastcrc's compiled CRC, as pymavlink uses it where it is installed."""
    return int(_mcrf4xx(extra, _mcrf4xx(data, 0xFFFF)))


_mcrf4xx = mavlink.mcrf4xx
_crc = _crc_python if _mcrf4xx is None else _crc_fast


class _Plan(NamedTuple):
    """What decoding one message type takes, looked up once per type."""

    msgtype: type
    unpacker: struct.Struct
    size: int
    extra: bytes
    """The type's CRC extra, as the byte added to its CRC."""
    fields: _Fields


_PLANS: dict[int, _Plan] = {}


def _plan_of(msg_id: int) -> _Plan | None:
    msgtype = mavlink.mavlink_map.get(msg_id)
    if msgtype is None:
        return None
    unpacker = msgtype.unpacker
    plan = _Plan(msgtype, unpacker, unpacker.size, _EXTRA[msgtype.crc_extra], _fields_of(msgtype))
    _PLANS[msg_id] = plan
    return plan


def _fields_of(msgtype: type) -> _Fields:
    """How ``decode`` turns an unpacked payload into the type's fields, worked out once.

    An array field is a list of its values; a string (struct's ``s``, one item) is its bytes
    with the trailing NULs taken off.
    """
    orders: list[int] = msgtype.orders  # type: ignore[attr-defined]
    lengths: list[int] = msgtype.lengths  # type: ignore[attr-defined]
    strings = _string_items(msgtype.unpacker.format)  # type: ignore[attr-defined]
    tips = [sum(lengths[:order]) for order in orders]  # each field's first unpacked item
    sizes = [lengths[order] for order in orders]
    stripped = [i for i, tip in enumerate(tips) if tip in strings]
    if not stripped and all(size == 1 for size in sizes) and len(orders) > 1:
        return operator.itemgetter(*tips)  # the common case: a reordering alone
    slots: list[Callable[[tuple[Any, ...]], Any]] = [
        operator.itemgetter(tip) if tip in strings or size == 1 else _array_getter(tip, size)
        for tip, size in zip(tips, sizes, strict=True)
    ]

    def fields(t: tuple[Any, ...]) -> list[Any]:
        out = [slot(t) for slot in slots]
        for i in stripped:
            out[i] = out[i].rstrip(b"\x00")
        return out

    return fields


def _array_getter(tip: int, size: int) -> Callable[[tuple[Any, ...]], list[Any]]:
    def get(t: tuple[Any, ...]) -> list[Any]:
        return list(t[tip : tip + size])

    return get


def _string_items(fmt: str) -> set[int]:
    """The indices of the items a struct format unpacks as bytes (its ``s`` codes)."""
    out: set[int] = set()
    item = 0
    for count, code in re.findall(r"(\d*)([a-zA-Z?])", fmt):
        if code == "s":
            out.add(item)
            item += 1
        elif code != "x":
            item += int(count or 1)
    return out
