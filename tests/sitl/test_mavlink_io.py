"""The SITL's endpoints: a ``udpin`` port is the SITL's alone."""

import socket

import pytest

from avalanche.errors import ConfigError
from sitl.mavlink_io import EndpointSpec, UdpEndpoint


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_udpin_port_is_refused_to_a_second_program() -> None:
    """With SO_REUSEADDR Linux would let another SITL or ground tool bind the same port, and
    the two would split what ground stations send: the second is refused, by name."""
    spec = EndpointSpec("udpin", "127.0.0.1", _free_port())
    first = UdpEndpoint(spec)
    try:
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        with other, pytest.raises(OSError):
            other.bind((spec.host, spec.port))
        with pytest.raises(ConfigError, match=f"--out.*{spec}: .*in use"):
            UdpEndpoint(spec)
    finally:
        first.close()
