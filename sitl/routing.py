"""MAVLink routing between the simulator's links, as ArduPilot's ``MAVLink_routing`` does it.

A companion on one link and a ground station on another see each other through the vehicle:
the companion's STATUSTEXTs reach QGroundControl or MAVProxy, a ground station's command for
the companion reaches it. The rules are ArduPilot's (libraries/GCS_MAVLink/MAVLink_routing.cpp):

- every message teaches a route: its sender (system, component) is reachable on the link it
  came in on (at most :data:`MAX_ROUTES` of them, as ArduPilot's 20: no memory grows with
  the number of senders); the vehicle's own components are never learnt;
- a HEARTBEAT goes to every other link that has not itself carried that sender;
- a message with no target, or target system 0, goes to every other link that has a route;
- a message for another system goes to the links where that system was heard; one for a
  component of ours that is not the simulator's own goes where that component was heard;
- RADIO_STATUS is never forwarded (a radio speaks for its own link only).

Forwarded frames are the bytes as they came, signature included: with signing on only
verified frames are parsed, and the receiver checks the sender's signature itself.
"""

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

MAX_ROUTES = 20
"""ArduPilot's MAVLINK_MAX_ROUTES."""
NOT_FORWARDED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})


@dataclass
class Router:
    """Which of the simulator's links (by index) a received message goes on to."""

    sysid: int
    components: frozenset[int]
    """The simulator's own components (autopilot, receiver): the messages for them stay."""
    routes: list[tuple[int, int, int]] = field(default_factory=list)
    """(system, component, link) learnt, oldest first."""

    def _learn(self, src: tuple[int, int], link: int) -> None:
        if src[0] == 0 or (src[0] == self.sysid and src[1] in self.components):
            return
        if (*src, link) in self.routes or len(self.routes) >= MAX_ROUTES:
            return
        self.routes.append((*src, link))

    def forward(self, msg: mavlink.MAVLink_message, link: int, links: int) -> list[int]:
        """The links (other than ``link``, of ``links``) that ``msg`` is to be sent on."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_msgId() in NOT_FORWARDED or (src[0] == self.sysid and src[1] in self.components):
            return []  # a radio's, or our own looped back
        self._learn(src, link)
        if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            known = {r[2] for r in self.routes if (r[0], r[1]) == src}
            return [i for i in range(links) if i != link and i not in known]
        system = int(getattr(msg, "target_system", 0) or 0)
        component = int(getattr(msg, "target_component", 0) or 0)
        if system == self.sysid and component in self.components:
            return []  # for the simulator itself, and no one else
        out: list[int] = []
        for r_sys, r_comp, r_link in self.routes:
            if r_link == link or r_link in out:
                continue
            if system == 0 or (
                system == r_sys and (component in (0, r_comp) or system != self.sysid)
            ):
                out.append(r_link)
        return sorted(out)
