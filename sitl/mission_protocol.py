"""The MAVLink mission protocol for the vehicle's three lists: mission, fence and rally.

Ground stations download all three on connecting (QGroundControl does); an upload is a
MISSION_COUNT answered by MISSION_REQUEST_INT for each item in turn, then MISSION_ACK. The
mission list is what AUTO flies (:mod:`sitl.autopilot.auto`); a fence list of inclusion
vertices becomes the autopilot's polygon fence.
"""

from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import Geodetic, ned_from_geodetic
from sitl.autopilot.auto import mission_items
from sitl.autopilot.core import Autopilot
from sitl.autopilot.modes import Severity
from sitl.mavlink_io import Link

MAX_ITEMS = 700
RETRY_S = 2.0
"""Sim seconds before an unanswered item request of an upload is sent again."""


@dataclass
class Upload:
    """An upload in progress."""

    mission_type: int
    count: int
    items: list[mavlink.MAVLink_message]
    link: Link
    sysid: int
    compid: int
    last_request_s: float


def _ack(msg: mavlink.MAVLink_message, result: int, mtype: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_mission_ack_message(
        msg.get_srcSystem(), msg.get_srcComponent(), result, mtype
    )


class MissionProtocol:
    """Downloads, uploads and clears the three lists."""

    def __init__(self, home: Geodetic, autopilot: Autopilot, now_s: Callable[[], float]) -> None:
        self.home = home
        self.autopilot = autopilot
        self.now_s = now_s
        self.lists: dict[int, list[mavlink.MAVLink_message]] = {
            mavlink.MAV_MISSION_TYPE_MISSION: [],
            mavlink.MAV_MISSION_TYPE_FENCE: [],
            mavlink.MAV_MISSION_TYPE_RALLY: [],
        }
        self.upload: Upload | None = None

    def poll(self) -> None:
        """Ask again for an item that did not come (UDP drops)."""
        if self.upload is not None and self.now_s() - self.upload.last_request_s > RETRY_S:
            self._request_next()

    def on_request_list(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        items = self.lists.get(mtype)
        if items is None:
            link.send(_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED, mtype))
            return
        link.send(
            mavlink.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), len(items), mtype
            )
        )

    def on_request(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        items = self.lists.get(mtype, [])
        if not 0 <= msg.seq < len(items):
            link.send(_ack(msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype))
            return
        item = items[msg.seq]
        item.target_system, item.target_component = msg.get_srcSystem(), msg.get_srcComponent()
        link.send(item)

    def on_count(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype not in self.lists:
            link.send(_ack(msg, mavlink.MAV_MISSION_UNSUPPORTED, mtype))
            return
        if not 0 <= msg.count <= MAX_ITEMS:
            link.send(_ack(msg, mavlink.MAV_MISSION_NO_SPACE, mtype))
            return
        if msg.count == 0:
            self._store(mtype, [])
            link.send(_ack(msg, mavlink.MAV_MISSION_ACCEPTED, mtype))
            return
        self.upload = Upload(
            mtype, msg.count, [], link, msg.get_srcSystem(), msg.get_srcComponent(), self.now_s()
        )
        self._request_next()

    def _request_next(self) -> None:
        up = self.upload
        if up is None:
            return
        up.last_request_s = self.now_s()
        up.link.send(
            mavlink.MAVLink_mission_request_int_message(
                up.sysid, up.compid, len(up.items), up.mission_type
            )
        )

    def on_item(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        """MISSION_ITEM_INT, or the float MISSION_ITEM older stations send."""
        up = self.upload
        if up is None:
            return
        if getattr(msg, "mission_type", 0) != up.mission_type or msg.seq != len(up.items):
            return
        if msg.get_type() == "MISSION_ITEM":
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        else:
            x, y = msg.x, msg.y
        up.items.append(
            mavlink.MAVLink_mission_item_int_message(
                0,
                0,
                msg.seq,
                msg.frame,
                msg.command,
                msg.current,
                msg.autocontinue,
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                x,
                y,
                msg.z,
                up.mission_type,
            )
        )
        if len(up.items) < up.count:
            self._request_next()
            return
        self.upload = None
        result = self._store(up.mission_type, up.items)
        link.send(mavlink.MAVLink_mission_ack_message(up.sysid, up.compid, result, up.mission_type))

    def on_clear_all(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        mtype = getattr(msg, "mission_type", 0)
        if mtype in self.lists:
            self._store(mtype, [])
        link.send(_ack(msg, mavlink.MAV_MISSION_ACCEPTED, mtype))

    def _store(self, mtype: int, items: list[mavlink.MAVLink_message]) -> int:
        if mtype == mavlink.MAV_MISSION_TYPE_FENCE:
            polygon = []
            for it in items:
                if it.command != mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
                    continue
                n, e, _ = ned_from_geodetic(self.home, Geodetic(it.x * 1e-7, it.y * 1e-7, 0.0))
                polygon.append((n, e))
            if items and len(polygon) < 3:
                self.autopilot.say(Severity.WARNING, "Fence: only inclusion polygons are supported")
                return int(mavlink.MAV_MISSION_UNSUPPORTED)
            self.autopilot.fence_polygon_ne_m = tuple(polygon)
            self.autopilot.say(Severity.INFO, f"Fence: polygon of {len(polygon)} vertices")
        if mtype == mavlink.MAV_MISSION_TYPE_MISSION:
            self.autopilot.set_mission(mission_items(items, self.home), self.home.alt_m)
        self.lists[mtype] = items
        return int(mavlink.MAV_MISSION_ACCEPTED)
