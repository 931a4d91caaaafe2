"""The link's faults (sitl.linkfaults): what they drop, delay and repeat, on the sim clock."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.linkfaults import (
    FaultyChannel,
    LinkFaultError,
    LinkFaults,
    parse_outage,
    split_timesync,
)


def channel(seed: int = 1, **faults: object) -> FaultyChannel:
    return FaultyChannel(LinkFaults(**faults), np.random.default_rng(seed))  # type: ignore[arg-type]


def test_loss_drops_about_the_share_asked_for_and_nothing_else_changes() -> None:
    ch = channel(loss=0.2)
    for i in range(10_000):
        ch.put(i * 0.02, i.to_bytes(4, "little"))
    delivered = ch.due(1e9)
    assert 1_850 <= ch.lost <= 2_150 and len(delivered) == 10_000 - ch.lost
    order = [int.from_bytes(d, "little") for d in delivered]
    assert order == sorted(order)


def test_latency_delays_within_its_jitter_and_never_reorders() -> None:
    ch = channel(latency_s=0.1)
    sent_at = {}
    for i in range(2_000):
        t = i * 0.02
        sent_at[i] = t
        ch.put(t, i.to_bytes(4, "little"))
    seen: list[tuple[float, int]] = []
    for k in range(4_100):
        now = k * 0.01
        seen += [(now, int.from_bytes(d, "little")) for d in ch.due(now)]
    assert [i for _, i in seen] == list(range(2_000))  # all of them, in order
    delays = np.array([now - sent_at[i] for now, i in seen])
    assert delays.min() >= 0.05 - 1e-9 and delays.max() <= 0.15 + 0.01 + 1e-9
    assert 0.09 <= delays.mean() <= 0.12


def test_an_outage_drops_exactly_its_window() -> None:
    ch = channel(outage=(10.0, 5.0))
    for k in range(1_000):
        ch.put(k * 0.02, k.to_bytes(4, "little"))
    kept = [int.from_bytes(d, "little") * 0.02 for d in ch.due(1e9)]
    assert ch.lost == 250
    assert not [t for t in kept if 10.0 <= t < 15.0]


def test_duplicates_arrive_twice_in_order() -> None:
    ch = channel(duplicate=0.1)
    for k in range(5_000):
        ch.put(k * 0.02, k.to_bytes(4, "little"))
    got = [int.from_bytes(d, "little") for d in ch.due(1e9)]
    assert 400 <= ch.duplicated <= 600 and len(got) == 5_000 + ch.duplicated
    assert got == sorted(got)


def test_the_same_seed_makes_the_same_faults() -> None:
    runs = []
    for _ in range(2):
        ch = channel(seed=7, loss=0.3, latency_s=0.2, duplicate=0.1)
        for k in range(500):
            ch.put(k * 0.02, k.to_bytes(4, "little"))
        runs.append(ch.due(1e9))
    assert runs[0] == runs[1]


def _frame(msg: mavlink.MAVLink_message, signed: bool = False) -> bytes:
    mav = mavlink.MAVLink(None, 1, 1)
    if signed:
        mav.signing.secret_key = bytes(32)
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    return bytes(msg.pack(mav))


def test_timesync_frames_are_split_out_of_a_datagram_whole() -> None:
    hb = _frame(mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))
    sync = _frame(mavlink.MAVLink_timesync_message(5, 6), signed=True)
    pos = _frame(mavlink.MAVLink_local_position_ned_message(1, 2, 3, 4, 5, 6, 7), signed=True)
    assert split_timesync(hb + sync + pos) == (sync, hb + pos)
    assert split_timesync(hb + pos) == (b"", hb + pos)
    # Not whole frames: left to the faults as they are, nothing split out.
    assert split_timesync(hb + sync[:-3]) == (b"", hb + sync[:-3])
    assert split_timesync(b"\x00junk") == (b"", b"\x00junk")


@pytest.mark.parametrize(
    ("faults", "says"),
    [
        ({"loss": 1.0}, "--link-loss: 1.0 is not a probability"),
        ({"loss": float("nan")}, "--link-loss: nan"),
        ({"duplicate": -0.1}, "--link-duplicate: -0.1"),
        ({"latency_s": 11.0}, "--link-latency: 11.0 s outside 0..10 s"),
        ({"outage": (5.0, 0.0)}, "--link-outage: 5.0:0.0"),
    ],
)
def test_out_of_range_faults_are_refused_naming_the_option(
    faults: dict[str, object], says: str
) -> None:
    with pytest.raises(LinkFaultError, match=says.replace(".", r"\.")):
        LinkFaults(**faults)  # type: ignore[arg-type]


@pytest.mark.parametrize("text", ["150", "a:b", "1:inf", "nan:1"])
def test_an_outage_is_t0_colon_duration(text: str) -> None:
    with pytest.raises(LinkFaultError, match="--link-outage"):
        parse_outage(text)
