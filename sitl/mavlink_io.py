"""MAVLink endpoints of the simulator: sockets, framing, per-link encoders and parsers.

An endpoint string is a pymavlink connection string: ``udpout:HOST:PORT`` sends to a listener
(QGroundControl on 14550, a companion on 14540) and hears its replies on the same socket;
``udpin:HOST:PORT`` (or ``udp:``) listens and answers whoever spoke last; ``tcpin:HOST:PORT``
accepts TCP clients (as ArduPilot's SITL does on 5760); ``tcp:HOST:PORT`` connects to one.

Every link has its own MAVLink encoder per component (so sequence numbers count per link, as
receivers expect) and its own parser. Datagrams are parsed one at a time from a clean parser:
a corrupt datagram is dropped and counted, and cannot swallow the next one.
"""

import errno
import logging
import socket
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import signing
from avalanche.mavframes import encode_frame, parse_datagram
from avalanche.udplink import local_address_to, reset_parser
from sitl.errors import ConfigError
from sitl.linkfaults import FaultyChannel, split_timesync

log = logging.getLogger(__name__)

KINDS = {"udpout", "udpin", "udp", "tcpin", "tcp"}
MAX_UDP_PEERS = 8
DATAGRAM_BYTES = 1400
"""Messages of one frame share datagrams up to this size (fits any Ethernet path MTU)."""


@dataclass(frozen=True)
class EndpointSpec:
    kind: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(text: str, field_name: str = "--out") -> EndpointSpec:
    """Parse ``KIND:HOST:PORT``; a malformed string is a ConfigError naming it."""
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in KINDS:
        raise ConfigError(
            field_name,
            f"{text!r} is not udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT or tcp:HOST:PORT",
        )
    kind, host, port_text = parts
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(field_name, f"{text!r}: port {port_text!r} is not a number") from None
    if not 0 < port < 65536:
        raise ConfigError(field_name, f"{text!r}: port {port} outside 1..65535")
    if not host:
        raise ConfigError(field_name, f"{text!r}: no host")
    return EndpointSpec("udpin" if kind == "udp" else kind, host, port)


Peer = tuple[str, int] | int


class Endpoint:
    """A non-blocking socket endpoint that moves bytes; framing is the Link's job."""

    stream = False

    def __init__(self, spec: EndpointSpec) -> None:
        self.spec = spec

    def sockets(self) -> list[socket.socket]:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def receive(self) -> list[tuple[Peer, bytes]]:
        raise NotImplementedError

    def close(self) -> None:
        for s in self.sockets():
            s.close()


class UdpEndpoint(Endpoint):
    def __init__(self, spec: EndpointSpec) -> None:
        super().__init__(spec)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.peers: list[tuple[str, int]] = []
        self.foreign = 0
        """udpout: datagrams from an address other than the peer's, dropped."""
        try:
            if spec.kind == "udpin":
                # Without SO_REUSEADDR: with it Linux lets a second program bind the same port
                # (and hands a port in use out again for port 0), and the two would split the
                # ground station's datagrams. A port in use is refused instead.
                self.sock.bind((spec.host, spec.port))
            else:
                peer = (socket.gethostbyname(spec.host), spec.port)
                # The one interface that leads to the peer (loopback for a loopback peer),
                # never all of them.
                self.sock.bind((local_address_to(peer), 0))
                self.peers = [peer]
        except OSError as exc:
            self.sock.close()
            raise ConfigError("--out", f"{spec}: {exc.strerror or exc}") from None

    def sockets(self) -> list[socket.socket]:
        return [self.sock]

    def send(self, data: bytes) -> None:
        for peer in self.peers:
            try:
                self.sock.sendto(data, peer)
            except OSError as exc:
                # Nobody listening yet (ICMP port unreachable), or a full buffer: UDP drops.
                if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN):
                    log.debug("send to %s failed: %s", peer, exc)

    def receive(self) -> list[tuple[Peer, bytes]]:
        out: list[tuple[Peer, bytes]] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:
                if exc.errno == errno.ECONNREFUSED:
                    continue
                return out
            if self.spec.kind == "udpin":
                if addr not in self.peers:
                    self.peers.append(addr)
                    del self.peers[:-MAX_UDP_PEERS]
            elif addr != self.peers[0]:
                # udpout talks to one address: what comes from elsewhere is not its peer's.
                self.foreign += 1
                continue
            out.append((addr, data))


class _TcpEndpoint(Endpoint):
    """TCP streams to some clients: send to all, read from each, forget the closed ones."""

    stream = True

    def __init__(self, spec: EndpointSpec) -> None:
        super().__init__(spec)
        self.clients: dict[int, socket.socket] = {}

    def sockets(self) -> list[socket.socket]:
        return list(self.clients.values())

    def send(self, data: bytes) -> None:
        for key, c in list(self.clients.items()):
            try:
                c.sendall(data)
            except OSError:
                self._drop(key)

    def _add(self, sock: socket.socket) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.clients[sock.fileno()] = sock

    def _drop(self, key: int) -> None:
        sock = self.clients.pop(key, None)
        if sock is not None:
            sock.close()

    def receive(self) -> list[tuple[Peer, bytes]]:
        out: list[tuple[Peer, bytes]] = []
        for key, c in list(self.clients.items()):
            while True:
                try:
                    data = c.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop(key)
                    break
                if not data:
                    self._drop(key)
                    break
                out.append((key, data))
        return out

    def close(self) -> None:
        for key in list(self.clients):
            self._drop(key)


class TcpServerEndpoint(_TcpEndpoint):
    """``tcpin:HOST:PORT``: accepts any number of clients (as ArduPilot's SITL on 5760)."""

    def __init__(self, spec: EndpointSpec) -> None:
        super().__init__(spec)
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((spec.host, spec.port))
            self.listener.listen(4)
        except OSError as exc:
            self.listener.close()
            raise ConfigError("--out", f"{spec}: {exc.strerror or exc}") from None
        self.listener.setblocking(False)

    def sockets(self) -> list[socket.socket]:
        return [self.listener, *super().sockets()]

    def receive(self) -> list[tuple[Peer, bytes]]:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:  # BlockingIOError: nobody waiting
                break
            self._add(conn)
        return super().receive()

    def close(self) -> None:
        super().close()
        self.listener.close()


class TcpClientEndpoint(_TcpEndpoint):
    """``tcp:HOST:PORT``: one connection to a listening peer."""

    def __init__(self, spec: EndpointSpec) -> None:
        super().__init__(spec)
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.connect((spec.host, spec.port))
        except OSError as exc:
            sock.close()
            raise ConfigError("--out", f"{spec}: {exc.strerror or exc}") from None
        self._add(sock)


def open_endpoint(spec: EndpointSpec) -> Endpoint:
    if spec.kind in ("udpout", "udpin"):
        return UdpEndpoint(spec)
    if spec.kind == "tcpin":
        return TcpServerEndpoint(spec)
    return TcpClientEndpoint(spec)


def _fresh_parser() -> mavlink.MAVLink:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


def _unsigned_allowed(mav: mavlink.MAVLink, msg_id: int) -> bool:
    return msg_id == signing.RADIO_STATUS


@dataclass
class LinkStats:
    received: int = 0
    sent: int = 0
    bad: int = 0
    forwarded: int = 0
    """Frames of other links sent on this one (routing)."""


@dataclass
class LinkFaultChannels:
    """A link's injected faults (:mod:`sitl.linkfaults`): one channel each way, on a clock."""

    tx: FaultyChannel
    rx: FaultyChannel
    clock: Callable[[], float]
    """Simulation seconds now."""
    exempt_timesync: bool = False
    """Lockstep: TIMESYNC frames pace the two programs and pass untouched."""

    def split(self, data: bytes) -> tuple[bytes, bytes]:
        """(the frames that pass untouched, the rest, for the faults) of a datagram."""
        return split_timesync(data) if self.exempt_timesync else (b"", data)


@dataclass
class Link:
    """One endpoint with its encoders (one per component), parsers and stream rates."""

    endpoint: Endpoint
    system_id: int
    signing_key: bytes | None = None
    """With a key, every message sent is signed and every one received must be (as ArduPilot
    with signing on: only RADIO_STATUS may come unsigned)."""
    link_id: int = 0
    guard: signing.StreamGuard | None = None
    """Replay protection shared with the program's other links (one is made if not given)."""
    encoders: dict[int, mavlink.MAVLink] = field(default_factory=dict)
    parsers: dict[Peer, mavlink.MAVLink] = field(default_factory=dict)
    intervals: dict[int, int] = field(default_factory=dict)
    """Message id → interval in ticks (0: off)."""
    next_due: dict[int, int] = field(default_factory=dict)
    stats: LinkStats = field(default_factory=LinkStats)
    faults: LinkFaultChannels | None = None
    _out: list[bytes] = field(default_factory=list)
    _out_len: int = 0

    def encoder(self, component: int) -> mavlink.MAVLink:
        enc = self.encoders.get(component)
        if enc is None:
            enc = mavlink.MAVLink(None, self.system_id, component)
            if self.signing_key is not None:
                enc.signing.secret_key = self.signing_key
                enc.signing.sign_outgoing = True
                enc.signing.link_id = self.link_id
                enc.signing.timestamp = signing.initial_timestamp()
            self.encoders[component] = enc
        return enc

    def _parser(self, key: Peer) -> mavlink.MAVLink:
        parser = self.parsers.get(key)
        if parser is None:
            parser = self.parsers[key] = _fresh_parser()
            if self.signing_key is not None:
                if self.guard is None:
                    self.guard = signing.StreamGuard(self.signing_key)
                self.guard.install(parser, allow_unsigned=_unsigned_allowed)
        return parser

    def send(self, msg: mavlink.MAVLink_message, component: int = 1) -> None:
        """Queue a message; ``flush`` sends the queue, several messages per datagram.

        Batching a frame's messages saves a system call and a wake-up of the receiver per
        message; MAVLink parsers take any number of whole messages from one datagram.
        """
        enc = self.encoder(component)
        raw = encode_frame(msg, enc)
        enc.seq = (enc.seq + 1) % 256
        self.stats.sent += 1
        self._queue(raw)

    def forward(self, raw: bytes) -> None:
        """Queue a frame as it came in on another link (routing): its bytes, signature and all."""
        self.stats.forwarded += 1
        self._queue(raw)

    def _queue(self, raw: bytes) -> None:
        if self._out_len + len(raw) > DATAGRAM_BYTES:
            self.flush()
        self._out.append(raw)
        self._out_len += len(raw)

    def flush(self) -> None:
        """Send what is queued (through the link's faults, if any, with what they now deliver)."""
        data = b"".join(self._out)
        self._out.clear()
        self._out_len = 0
        f = self.faults
        if f is None:
            if data:
                self.endpoint.send(data)
            return
        sync, rest = f.split(data)
        now = f.clock()
        if rest:
            f.tx.put(now, rest)
        for due in f.tx.due(now):
            self.endpoint.send(due)
        if sync:
            self.endpoint.send(sync)

    def _arrivals(self) -> list[tuple[Peer, bytes]]:
        arrived = self.endpoint.receive()
        f = self.faults
        if f is None:
            return arrived
        now = f.clock()
        out: list[tuple[Peer, bytes]] = []
        for peer, data in arrived:
            sync, rest = f.split(data)
            if rest:
                f.rx.put(now, rest)
            if sync:
                out.append((peer, sync))
        # What the faults deliver now, then the exempt frames: a lockstep answer is the last
        # of what its sender said for the frame, so what came with it is handled first.
        # (Faults are put on datagram links only: every datagram goes to parser 0.)
        delivered: list[tuple[Peer, bytes]] = [(0, d) for d in f.rx.due(now)]
        return delivered + out

    def receive(self) -> Iterable[mavlink.MAVLink_message]:
        """Every message that arrived since the last call, in arrival order."""
        for peer, data in self._arrivals():
            parser = self._parser(peer if self.endpoint.stream else 0)
            try:
                if self.endpoint.stream:
                    msgs = parser.parse_buffer(data) or []
                else:
                    msgs, partial = parse_datagram(parser, data)
                    if partial:
                        self.stats.bad += 1  # a datagram ending in a partial message
            except Exception:
                self.stats.bad += 1
                reset_parser(parser)
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.stats.bad += 1
                    continue
                self.stats.received += 1
                yield m

    def close(self) -> None:
        self.flush()
        self.endpoint.close()
