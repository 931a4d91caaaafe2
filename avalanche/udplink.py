"""Pieces of a MAVLink UDP link that the SITL and the companion both need."""

import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink


def local_address_to(peer: tuple[str, int]) -> str:
    """The local address of the interface that routes to ``peer``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect(peer)  # sends nothing: asks the kernel which interface routes there
        return str(probe.getsockname()[0])


def reset_parser(mav: mavlink.MAVLink) -> None:
    """Forget a pymavlink parser's partial message: a datagram never continues in the next."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False
