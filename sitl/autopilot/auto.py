"""AUTO: the mission a ground station uploaded, flown as ArduCopter's ModeAuto flies it.

The commands a search team's ground station sends (QGroundControl, MAVProxy ``wp load``):

===========================  ==============================================================
command                      flown as
===========================  ==============================================================
NAV_TAKEOFF (22)             climb to its altitude (on the ground: take off; item 0 is home)
NAV_WAYPOINT (16)            fly to it on an S-curve leg (:mod:`sitl.autopilot.scurve`),
                             reached within WPNAV_RADIUS, then hold for param1 s; with no
                             hold and a waypoint next, through it, rounding the corner;
                             lat/lon 0 is here, altitude 0 the current one
NAV_LOITER_TIME (19)         fly to it, then hold for param1 s
NAV_RETURN_TO_LAUNCH (20)    RTL's climb, return, loiter and land, as the RTL mode
NAV_LAND (21)                fly to it (lat/lon 0: here) at the current altitude, then land
DO_CHANGE_SPEED (178)        the speed its type names (as MAV_CMD_DO_CHANGE_SPEED), as the
                             navigation item before it starts (AP_Mission's DO commands)
anything else                skipped, with a STATUSTEXT
===========================  ==============================================================

As ArduCopter: AUTO is refused while armed on the ground unless the first navigation command
is a take-off ("Auto: Missing Takeoff Cmd"), arming in AUTO is refused (the autopilot's
ARMABLE modes), a landing ends disarmed, and at the end of the mission the vehicle holds where
it is ("Mission complete"). MISSION_CURRENT is announced at every change of item and
MISSION_ITEM_REACHED at every item reached (the Simulation sends both). Altitudes are above
home in the relative frames (3, 6) and above mean sea level in the global ones (0, 5); the
terrain frames (10, 11) are taken as relative (there is no terrain database here).
"""

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any

from avalanche import Geodetic, ned_from_geodetic
from sitl.autopilot import control as ctl
from sitl.autopilot import scurve
from sitl.autopilot.modes import Severity

if TYPE_CHECKING:
    from sitl.autopilot.core import Autopilot, Estimate

NAV_WAYPOINT = 16
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178
NAV_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF}
ABSOLUTE_FRAMES = {0, 5}
TERRAIN_FRAMES = {10, 11}
LEG_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND}
"""Flown as a leg to their position (NAV_LAND only where it has one)."""
THROUGH_TO = {NAV_WAYPOINT, NAV_LOITER_TIME}
"""A waypoint without a hold is flown through (not stopped at) when one of these is next
(ModeAuto ``set_next_wp``; before a landing, RTL or take-off it stops)."""
TAKEOFF_REACHED_M = 0.5
MAX_DO_COMMANDS_PER_STEP = 50


@dataclass(frozen=True)
class MissionItem:
    """One uploaded item, placed in the local frame."""

    seq: int
    command: int
    params: tuple[float, float, float, float]
    ne_m: tuple[float, float] | None
    """North/east of the EKF origin; None: where the vehicle is when the item starts."""
    alt_m: float | None
    """Altitude (above home if ``relative``, else above mean sea level); None: the current."""
    relative: bool = True


def mission_items(msgs: Sequence[Any], origin: Geodetic) -> list[MissionItem]:
    """MISSION_ITEM_INT messages (as stored by the mission protocol) as local items."""
    items = []
    for m in msgs:
        ne = None
        if m.x or m.y:
            n, e, _ = ned_from_geodetic(origin, Geodetic(m.x * 1e-7, m.y * 1e-7, origin.alt_m))
            ne = (n, e)
        alt = float(m.z)
        keep_alt = alt == 0.0 and m.command in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND)
        items.append(
            MissionItem(
                seq=int(m.seq),
                command=int(m.command),
                params=(float(m.param1), float(m.param2), float(m.param3), float(m.param4)),
                ne_m=ne,
                alt_m=None if keep_alt else alt,
                relative=int(m.frame) not in ABSOLUTE_FRAMES,
            )
        )
    return items


class Stage(Enum):
    GO = "go"
    HOLD = "hold"
    LAND = "land"
    RTL = "rtl"
    DONE = "done"


class AutoMission:
    """The mission and where the vehicle is in it (see the module doc)."""

    def __init__(self, items: list[MissionItem], origin_alt_m: float) -> None:
        self.items = items
        self.origin_alt_m = origin_alt_m
        self.index = 1
        self.stage = Stage.DONE
        self.target: tuple[float, float, float] | None = None
        self.nav: scurve.WaypointNav | None = None
        """The waypoint controller while legs follow each other (None before the first)."""
        self.done_do: set[int] = set()
        """Indices of the DO commands already run (each runs once a start of AUTO)."""
        self.hold_until_s = 0.0
        self.events: list[tuple[str, int]] = []
        """("current", seq) and ("reached", seq), for the Simulation to send."""

    @property
    def current_seq(self) -> int:
        return self.items[self.index].seq if self.index < len(self.items) else len(self.items)

    def _first_nav(self) -> MissionItem | None:
        return next((it for it in self.items[1:] if it.command in NAV_COMMANDS), None)

    def refusal(self, armed: bool, landed: bool) -> str | None:
        """Why AUTO cannot start now, or None."""
        first = self._first_nav()
        if first is None:
            return "Auto: Missing mission"
        if armed and landed and first.command != NAV_TAKEOFF:
            return "Auto: Missing Takeoff Cmd"
        return None

    def start(self, ap: "Autopilot", now_s: float) -> None:
        self.index = 1
        self.done_do = set()
        self.nav = None
        self._begin(ap, now_s)

    # --- items -----------------------------------------------------------------------------

    def _down(self, ap: "Autopilot", it: MissionItem, current_d: float) -> float:
        """The item's altitude as local down; ``current_d`` where it keeps the current one."""
        if it.alt_m is None:
            return current_d
        if it.relative:
            return ap.home_ned_m[2] - it.alt_m
        return self.origin_alt_m - it.alt_m

    def _begin(self, ap: "Autopilot", now_s: float) -> None:
        """Start the item at ``index``: a navigation command, with the DO commands that follow
        it run at once (AP_Mission starts a nav command's DO commands as the nav command
        starts: a DO_CHANGE_SPEED after a waypoint sets the speed of the leg to it and on);
        DO commands before the first navigation command run as the mission starts."""
        est = ap.last_est
        assert est is not None
        for _ in range(MAX_DO_COMMANDS_PER_STEP):
            if self.index >= len(self.items):
                self.stage = Stage.DONE
                self.target = None
                ap.say(Severity.INFO, "Mission complete")
                self.events.append(("current", self.current_seq))
                return
            it = self.items[self.index]
            if it.command in NAV_COMMANDS:
                self.events.append(("current", it.seq))
                self._run_do_commands(ap, self.index + 1)
                self._begin_nav(ap, it, est, now_s)
                return
            self._run_do_commands(ap, self.index)
            self.index += 1

    def _run_do_commands(self, ap: "Autopilot", start: int) -> None:
        """The DO commands from ``start`` up to the next navigation command, each once."""
        for k in range(start, min(len(self.items), start + MAX_DO_COMMANDS_PER_STEP)):
            it = self.items[k]
            if it.command in NAV_COMMANDS:
                return
            if k in self.done_do:
                continue
            self.done_do.add(k)
            if it.command == DO_CHANGE_SPEED:
                ap.change_speed(it.params[0], it.params[1])
            else:
                ap.say(Severity.WARNING, f"Auto: skipping unsupported command {it.command}")

    def _begin_nav(self, ap: "Autopilot", it: MissionItem, est: "Estimate", now_s: float) -> None:
        if it.command == NAV_TAKEOFF:
            self.nav = None
            d = self._down(ap, it, est.pos_ned_m[2])
            here = est.pos_ned_m
            self.target = (here[0], here[1], min(d, here[2]))
            if ap.landed:
                ap.start_takeoff(self.target, now_s)
            self.stage = Stage.GO
        elif it.command == NAV_RETURN_TO_LAUNCH:
            self.nav = None
            ap.start_rtl(now_s)
            self.stage = Stage.RTL
        elif it.command == NAV_LAND and it.ne_m is None:
            self.nav = None
            self.stage = Stage.LAND
        else:
            here = (ap.ref.pn, ap.ref.pe, est.pos_ned_m[2])
            self.target = self._destination(ap, it, here)
            self._fly_leg(ap, it, self.target)
            self.stage = Stage.GO

    def _destination(
        self, ap: "Autopilot", it: MissionItem, here: tuple[float, float, float]
    ) -> tuple[float, float, float]:
        """Where the item flies to; what it leaves out is ``here``'s (north, east, down)."""
        n, e = it.ne_m if it.ne_m is not None else (here[0], here[1])
        return (n, e, self._down(ap, it, here[2]))

    def _fly_leg(self, ap: "Autopilot", it: MissionItem, dest: tuple[float, float, float]) -> None:
        """The leg to ``dest``: on from the last leg's waypoint, or from where the reference
        would stop; through ``dest`` if no hold and a waypoint follow (``set_next_wp``)."""
        lim = ap.nav_limits()
        if self.nav is None:
            start = ctl.stopping_point(ap.ref, ap.limits(), ap.pos_gains.pos_xy_p)
            self.nav = scurve.WaypointNav(lim, start)
        self.nav.set_destination(dest, lim)
        nxt = self._next_nav(self.index + 1)
        through = it.command == NAV_WAYPOINT and it.params[0] <= 0.0
        if through and nxt is not None and nxt.command in THROUGH_TO:
            self.nav.set_next(self._destination(ap, nxt, dest))

    def _next_nav(self, start: int) -> MissionItem | None:
        return next((it for it in self.items[start:] if it.command in NAV_COMMANDS), None)

    def _next(self, ap: "Autopilot", now_s: float) -> None:
        self.events.append(("reached", self.items[self.index].seq))
        self.index += 1
        self._begin(ap, now_s)

    # --- the outer loop --------------------------------------------------------------------

    def step(
        self, ap: "Autopilot", now_s: float, est: "Estimate", limits: ctl.MotionLimits
    ) -> None:
        """One outer-loop step of AUTO: move the reference, move on when an item is done."""
        if self.stage is Stage.RTL:
            ap.rtl_step(now_s, est, limits)
            return
        if self.stage is Stage.LAND:
            ap.land_step(est, limits)
            return
        it = self.items[self.index] if self.index < len(self.items) else None
        if self.stage is Stage.GO and it is not None and it.command in LEG_COMMANDS:
            self._leg_step(ap, now_s, est, it)
            return
        if self.stage is Stage.GO and it is not None and self.target is not None:
            if abs(est.pos_ned_m[2] - self.target[2]) < TAKEOFF_REACHED_M:  # take-off
                self._next(ap, now_s)
        elif self.stage is Stage.HOLD and now_s >= self.hold_until_s:
            self._next(ap, now_s)
        ap.ref = ap.laws.shape_reference(
            ap.ref, self.target, (0.0, 0.0, 0.0), limits, ap.pos_gains.pos_xy_p, ap.outer_dt_s
        )

    def _leg_step(self, ap: "Autopilot", now_s: float, est: "Estimate", it: MissionItem) -> None:
        """Along the leg's S-curve; at its waypoint (``reached_wp_destination``) on to what
        the item does there: land, hold, or the next item."""
        nav = self.nav
        assert nav is not None
        p, v, a = nav.advance(ap.outer_dt_s, est.pos_ned_m, est.vel_ned_m_s, ap.pos_gains.pos_xy_p)
        ap.ref = ctl.Reference(*p, *v, *a)
        if not nav.reached:
            return
        if it.command == NAV_LAND:
            self.nav = None
            self.stage = Stage.LAND
        elif it.params[0] > 0:
            self.stage = Stage.HOLD
            self.hold_until_s = now_s + it.params[0]
        else:
            self._next(ap, now_s)

    @property
    def landing(self) -> bool:
        """Whether the vehicle is landing (a landing that touches down ends disarmed)."""
        return self.stage in (Stage.LAND, Stage.RTL)
