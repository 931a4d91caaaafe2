"""The one UDP address the companion talks to: the vehicle's, and no one else's.

pymavlink's ``udpin`` connection answers every address that ever sent it a datagram, and its
``udpout`` connection reads datagrams from any address. On a network shared with other
programs (any process on the host, for a loopback port), one datagram to the companion's port
would then receive a copy of the whole setpoint stream, and a spoofed HEARTBEAT saying RTL
would be taken as the vehicle's. :class:`UdpPeer` reads the socket itself, so that every
datagram is known by its sender:

- ``udpout:HOST:PORT``: the peer is that address from the start;
- ``udpin:HOST:PORT``: the peer is the address of the first datagram that carried a message
  of the vehicle's autopilot (its heartbeat, or in lockstep its first TIMESYNC); until then
  nothing is sent (there is no one to send to), afterwards nothing from elsewhere is read.

Datagrams from any other address are dropped unread and counted. With signing on, a spoofed
first message fails its signature and locks nothing.

A listening socket is the companion's alone. pymavlink binds ``udpin`` with SO_REUSEADDR, with
which Linux binds a second such socket to a port already taken, and even hands a port in use
out again for port 0 (155 times in 3,000 binds here): two programs on one machine would then
split a vehicle's stream, and one of them would answer the other's vehicle (a test flight lost
its vehicle that way to a simulation run beside it). :class:`UdpPeer` binds the address again
without it: a port in use is refused (EADDRINUSE), port 0 is a port no one else holds.
"""

import errno
import logging
import select
import socket
from collections.abc import Iterator

from pymavlink import mavutil

from avalanche.udplink import local_address_to

log = logging.getLogger(__name__)

Address = tuple[str, int]
MAX_DATAGRAM = 65535


def bind_exclusively(conn: mavutil.mavudp) -> None:
    """Replace pymavlink's listening socket by one bound to the address it was asked for
    (``HOST:PORT``; port 0: any free one), without SO_REUSEADDR (module doc). Raises OSError
    (EADDRINUSE) where another socket holds the port."""
    host, _, port = str(conn.address).rpartition(":")
    conn.port.close()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, int(port)))
    except OSError:
        sock.close()
        raise
    sock.setblocking(False)
    conn.port = sock
    conn.fd = sock.fileno()


class UdpPeer:
    """Reads and writes one pymavlink UDP connection's socket for a single peer (module doc)."""

    def __init__(self, conn: mavutil.mavudp) -> None:
        self.listening = bool(conn.udp_server)
        if self.listening:
            bind_exclusively(conn)
        self.sock: socket.socket = conn.port
        self.peer: Address | None = None
        if not self.listening:
            host, port = conn.destination_addr
            self.peer = (socket.gethostbyname(host), int(port))
            # Unbound, the socket would take any interface at its first send: bind the one
            # that leads to the peer (loopback for a loopback peer).
            self.sock.bind((local_address_to(self.peer), 0))
        self.foreign = 0
        """Datagrams from another address, dropped."""

    def lock(self, addr: Address) -> None:
        """From now on talk to ``addr`` only (the vehicle has spoken from there)."""
        if self.peer is None:
            self.peer = addr
            log.info("vehicle at %s:%d: datagrams from elsewhere are ignored", *addr)

    def wait(self, timeout_s: float) -> bool:
        """Whether a datagram is waiting, after up to ``timeout_s`` (wall)."""
        readable, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        return bool(readable)

    def receive(self) -> Iterator[tuple[Address, bytes]]:
        """Every datagram waiting from an admissible address, without blocking."""
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                if exc.errno == errno.ECONNREFUSED:  # an earlier send found no listener
                    continue
                return
            if self.peer is not None and addr != self.peer:
                if self.foreign == 0:
                    log.warning(
                        "ignoring datagrams from %s:%d: the vehicle is at %s:%d",
                        *addr,
                        *self.peer,
                    )
                self.foreign += 1
                continue
            yield addr, data

    def send(self, data: bytes) -> None:
        if self.peer is None:
            return  # udpin, the vehicle not heard yet: no one to talk to
        try:
            self.sock.sendto(data, self.peer)
        except OSError as exc:
            # Nobody listening yet (ICMP port unreachable) or a full buffer: UDP drops.
            if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN):
                log.debug("send to %s:%d failed: %s", *self.peer, exc)
