"""MAVLink routing between the SITL's links, by ArduPilot's rules (sitl.routing)."""

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.routing import MAX_ROUTES, Router

COMPANION = (1, 191)
GCS = (255, 190)


def router() -> Router:
    return Router(1, frozenset({1, 158}))


def frame(msg: mavlink.MAVLink_message, src: tuple[int, int]) -> mavlink.MAVLink_message:
    """``msg`` as it arrives: packed by ``src`` and parsed again."""
    raw = msg.pack(mavlink.MAVLink(None, *src))
    parsed = mavlink.MAVLink(None).parse_buffer(bytearray(raw))
    assert parsed is not None
    return parsed[0]


def heartbeat(src: tuple[int, int]) -> mavlink.MAVLink_message:
    return frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), src)


def statustext(src: tuple[int, int]) -> mavlink.MAVLink_message:
    return frame(mavlink.MAVLink_statustext_message(6, b"VICTIM 1"), src)


def command(src: tuple[int, int], target: tuple[int, int]) -> mavlink.MAVLink_message:
    msg = mavlink.MAVLink_command_long_message(*target, 31010, 0, 0, 0, 0, 0, 0, 0, 0)
    return frame(msg, src)


def test_a_broadcast_goes_to_the_links_where_someone_was_heard() -> None:
    r = router()
    assert r.forward(statustext(COMPANION), 0, 3) == []  # no one heard on links 1, 2 yet
    r.forward(heartbeat(GCS), 1, 3)
    assert r.forward(statustext(COMPANION), 0, 3) == [1]
    assert r.forward(statustext(GCS), 1, 3) == [0]  # the companion was heard on link 0


def test_a_heartbeat_goes_to_every_other_link_but_those_its_sender_is_on() -> None:
    r = router()
    assert r.forward(heartbeat(COMPANION), 0, 3) == [1, 2]
    r.forward(heartbeat(COMPANION), 2, 3)  # the same sender heard on link 2 too
    assert r.forward(heartbeat(COMPANION), 0, 3) == [1]


def test_a_message_for_the_vehicle_itself_stays() -> None:
    r = router()
    r.forward(heartbeat(COMPANION), 0, 2)
    r.forward(heartbeat(GCS), 1, 2)
    assert r.forward(command(GCS, (1, 1)), 1, 2) == []  # the autopilot
    assert r.forward(command(GCS, (1, 158)), 1, 2) == []  # the receiver, ours too
    assert r.forward(command(GCS, (1, 191)), 1, 2) == [0]  # the companion, on link 0
    assert r.forward(command(GCS, (1, 0)), 1, 2) == [0]  # any component of the system


def test_a_message_for_another_system_goes_only_where_that_system_was_heard() -> None:
    r = router()
    r.forward(heartbeat((7, 1)), 2, 3)
    r.forward(heartbeat(GCS), 1, 3)
    assert r.forward(command(GCS, (7, 5)), 1, 3) == [2]
    assert r.forward(command(GCS, (9, 1)), 1, 3) == []  # never heard of


def test_radio_status_and_our_own_looped_back_are_never_forwarded() -> None:
    r = router()
    r.forward(heartbeat(GCS), 1, 2)
    radio = frame(mavlink.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7), (3, 68))
    assert r.forward(radio, 0, 2) == []
    assert r.forward(statustext((1, 1)), 0, 2) == []


def test_routes_are_bounded_whatever_the_number_of_senders() -> None:
    r = router()
    for sysid in range(2, 200):
        r.forward(heartbeat((sysid, 1)), sysid % 3, 3)
    assert len(r.routes) == MAX_ROUTES
