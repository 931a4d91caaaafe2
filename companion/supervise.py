"""Closed-loop supervision: believe the vehicle, not the plan.

Every control tick in flight, :class:`Supervisor` compares what the vehicle and the receiver
*report* with what the mission expects, and names the first departure beyond the bounds
below as a :class:`~companion.outcome.Fault` with the safe action to take:

=================  ==========================================================  ===========
fault              when                                                        action
=================  ==========================================================  ===========
VEHICLE_CRASHED    HEARTBEAT says disarmed after the autopilot's "Crash:"       none left
                   STATUSTEXT (its crash check)
VEHICLE_DISARMED   HEARTBEAT says disarmed (for any other reason), or the       none left
                   autopilot's "Disarming motors" STATUSTEXT came after its
                   last "Arming motors" (it goes out at once; HEARTBEAT at 1 Hz)
MODE_CHANGED       HEARTBEAT's custom_mode is not the one the phase flies in   none: the
                                                                               pilot or the
                                                                               autopilot's
                                                                               failsafe has
                                                                               it
VEHICLE_LANDED     EXTENDED_SYS_STATE says ON_GROUND                           LAND
TOO_LOW            height above the terrain plane (or, lower, the rangefinder's    RTL
                   tilt-corrected reading) below ``min_height_m``
BATTERY_LOW        SYS_STATUS's battery_remaining below ``battery_reserve_pct``     RTL
                   plus what the way home costs at the rate used so far (not on
                   the way home already)
TRACKING           reported position ``pos_h_m`` / ``pos_v_m`` or velocity     RTL
                   ``vel_m_s`` away from the setpoint, for ``sustain_s``
RECEIVER_SILENT    no reading delivered for ``receiver_timeout_s`` while the     RTL
                   vehicle is heard
RECEIVER_CLOCK     ``clock_strikes`` readings in a row older than              RTL
                   ``reading_max_age_s`` when delivered, or stamped ahead of
                   the vehicle's clock
=================  ==========================================================  ===========

A TRACKING fault while the vehicle leans at least :data:`LEAN_LIMIT_SHARE` of the autopilot's
lean limit (ANGLE_MAX, from the parameters it sent) says so: the vehicle has no authority left,
as in a wind stronger than it can fly against.

Positions older than ``position_max_age_s`` (lost on the link) are not compared: a stale
position measures the link, not the vehicle. A link out altogether is not a departure of the
vehicle: the mission holds for it (:mod:`companion.mission.linkhold`) and then calls
:meth:`Supervisor.restart`.

RTL is the default safe action: the autopilot flies it on its own, whatever becomes of the
companion. LAND is for a vehicle already on the ground, where RTL would take off again.
"""

import math
from dataclasses import dataclass

from companion.outcome import Fault
from companion.trajectory import State
from companion.vehicle import GUIDED, LAND, READING_MAX_LEAD_S, RTL, ArvaReading, Telemetry

ON_GROUND = 1
"""MAV_LANDED_STATE_ON_GROUND."""
CRASH_TEXT_WITHIN_S = 5.0
"""A "Crash:" STATUSTEXT this recent explains a disarm (ArduCopter sends it just before)."""
MODE_NAMES = {GUIDED: "GUIDED", RTL: "RTL", LAND: "LAND"}
LEAN_LIMIT_SHARE = 0.9
"""A TRACKING fault leaning at least this share of ANGLE_MAX says the vehicle is at its limit."""


@dataclass(frozen=True)
class Bounds:
    """How far the vehicle and the receiver may depart from the mission's expectations."""

    pos_h_m: float = 6.0
    pos_v_m: float = 3.0
    vel_m_s: float = 3.0
    sustain_s: float = 2.0
    position_max_age_s: float = 0.75
    min_height_m: float = 0.75
    receiver_timeout_s: float = 10.0
    """A reading a second: over a link losing 30 % of its datagrams, 5 s go unheard about
    once a mission, 10 s once in a million readings."""
    reading_max_age_s: float = 1.0
    reading_max_lead_s: float = READING_MAX_LEAD_S
    clock_strikes: int = 3
    battery_reserve_pct: int = 20
    """Kept for landing and the unforeseen: ArduCopter's own battery failsafe does nothing by
    default (BATT_FS_LOW_ACT 0), so the companion is the one that turns back. It turns back
    earlier when the way home costs more (:meth:`Supervisor.homeward_cost_pct`)."""
    return_speed_m_s: float = 5.0
    """The speed the way home is costed at (the companion's own cruise speed; ArduCopter's RTL
    flies at RTL_SPEED or WPNAV_SPEED, usually faster)."""
    descent_m_s: float = 1.5
    home_margin: float = 1.5
    """The way home's cost is taken this many times over: a headwind home, a slower RTL."""
    landing_s: float = 30.0
    """Added to the way home: RTL's climb, its loiter over home, the final descent."""
    rate_after_s: float = 60.0
    rate_after_pct: int = 3
    """The rate of use is known once this long has been flown and this much used."""


@dataclass(frozen=True)
class Departure:
    """A named fault, why, and the mode to command (None: nothing left to command)."""

    fault: Fault
    why: str
    action: int | None


def _cos_tilt(tm: Telemetry) -> float:
    """The cosine of the angle between the body's down axis and the vertical (the lean)."""
    _, qx, qy, _ = tm.attitude
    return 1.0 - 2.0 * (qx * qx + qy * qy)


def _at_lean_limit(tm: Telemetry) -> str:
    """Why a vehicle may fall behind, if its attitude says so: leaning at the limit the
    autopilot allows, it has no authority left, as in a wind stronger than it can fly against.
    ``""`` when not, or when the limit is not known. The limit: ArduCopter 4.6's ANGLE_MAX
    (centidegrees; 3000 on its SITL), or ATC_ANGLE_MAX (degrees), its name in later versions."""
    if tm.params.get("ATC_ANGLE_MAX", 0.0) > 0.0:
        name, limit_deg = "ATC_ANGLE_MAX", tm.params["ATC_ANGLE_MAX"]
    elif tm.params.get("ANGLE_MAX", 0.0) > 0.0:
        name, limit_deg = "ANGLE_MAX", tm.params["ANGLE_MAX"] / 100.0
    else:
        return ""
    lean_deg = math.degrees(math.acos(max(-1.0, min(1.0, _cos_tilt(tm)))))
    if lean_deg < LEAN_LIMIT_SHARE * limit_deg:
        return ""
    return (
        f", leaning {lean_deg:.0f}° of the {limit_deg:.0f}° it may ({name}): no authority"
        " left, as in more wind than it can fly against"
    )


class Supervisor:
    """Watches the vehicle and the receiver; see the module doc."""

    def __init__(self, bounds: Bounds | None = None) -> None:
        self.bounds = bounds or Bounds()
        self.last_reading_s: float | None = None
        """Vehicle time of the last reading delivered in time (None: none yet)."""
        self._strikes = 0
        self._off_since: float | None = None
        self._battery_first: tuple[float, int] | None = None
        """The first battery level supervised, and when: the rate of use is measured from it."""

    def restart(self, now_s: float) -> None:
        """The vehicle is heard again after an outage: judge it afresh from ``now_s``."""
        if self.last_reading_s is not None:
            self.last_reading_s = max(self.last_reading_s, now_s)
        self._strikes = 0
        self._off_since = None

    def start_listening(self, now_s: float) -> None:
        """The receiver is expected from now on (it was heard before take-off)."""
        if self.last_reading_s is None:
            self.last_reading_s = now_s

    def admit(self, r: ArvaReading, now_s: float) -> bool:
        """Whether a reading delivered at ``now_s`` is live; counts stale ones as strikes.

        Before the receiver is listened to (take-off, or a take-over), a stale reading is only
        dropped: a link can deliver a backlog from before this companion connected.
        """
        age = now_s - r.time_s
        if -self.bounds.reading_max_lead_s <= age <= self.bounds.reading_max_age_s:
            if self.last_reading_s is not None:
                self.last_reading_s = now_s
            self._strikes = 0
            return True
        if self.last_reading_s is not None:
            self._strikes += 1
        return False

    def check(
        self,
        now_s: float,
        tm: Telemetry,
        mode: int,
        commanded: State | None,
        terrain_down_m: float | None,
        homeward: bool = False,
    ) -> Departure | None:
        """The first departure from the expected flight at ``now_s``, or None.

        ``mode``: the custom_mode the phase flies in; ``commanded``: the setpoint last sent
        (None: none to track); ``terrain_down_m``: the terrain plane's down coordinate below
        the vehicle (None: not checked); ``homeward``: the mission is already bringing the
        vehicle home (the battery reserve is for that).
        """
        b = self.bounds
        if not tm.armed or disarm_text(tm, now_s) is not None:
            crash = crash_text(tm, now_s)
            if crash is not None:
                return Departure(Fault.VEHICLE_CRASHED, f"the vehicle crashed ({crash})", None)
            return Departure(Fault.VEHICLE_DISARMED, "the vehicle disarmed in flight", None)
        if tm.custom_mode != mode:
            name = MODE_NAMES.get(mode, str(mode))
            return Departure(
                Fault.MODE_CHANGED, f"vehicle left {name} (mode {tm.custom_mode})", None
            )
        if tm.landed_state == ON_GROUND:
            # The autopilot's land detector has its own debounce: believe it at once.
            return Departure(Fault.VEHICLE_LANDED, "the vehicle is on the ground", LAND)
        pos = tm.pos_ned_m
        if pos is not None and terrain_down_m is not None:
            height = terrain_down_m - pos[2]
            if now_s - tm.rangefinder_time_s <= b.position_max_age_s and tm.rangefinder_m:
                # Snow the plane does not know of (a deposit, a block): the rangefinder sees it.
                height = min(height, tm.rangefinder_m * _cos_tilt(tm))
            if height < b.min_height_m:
                shown = math.floor(height * 100.0) / 100.0  # 0.7496 is not "0.75", at least 0.75
                return Departure(
                    Fault.TOO_LOW,
                    f"{shown:.2f} m above the snow (at least {b.min_height_m:g})",
                    RTL,
                )
        departure = None if homeward else self._battery(now_s, tm)
        if departure is not None:
            return departure
        departure = self._tracking(now_s, tm, commanded)
        if departure is not None:
            return departure
        return self._receiver(now_s)

    def _battery(self, now_s: float, tm: Telemetry) -> Departure | None:
        b = self.bounds
        battery = tm.battery_remaining_pct
        if battery < 0:
            return None  # not reported
        if self._battery_first is None:
            self._battery_first = (now_s, battery)
        cost, distance = self.homeward_cost_pct(now_s, tm)
        if battery >= b.battery_reserve_pct + cost:
            return None
        if cost <= 0.0:
            why = f"battery at {battery} % (reserve {b.battery_reserve_pct} %): going home"
        else:
            why = (
                f"battery at {battery} %: about {cost:.0f} % to come home from {distance:.0f} m"
                f" and the {b.battery_reserve_pct} % reserve: going home"
            )
        return Departure(Fault.BATTERY_LOW, why, RTL)

    def homeward_cost_pct(self, now_s: float, tm: Telemetry) -> tuple[float, float]:
        """What bringing the vehicle home costs, in battery percent, at the rate it has used
        since supervision began, ``home_margin`` times over (0 while the rate is not known);
        and the horizontal distance home, metres."""
        b = self.bounds
        first, pos, home = self._battery_first, tm.pos_ned_m, tm.home_ned_m
        if first is None or pos is None or home is None:
            return 0.0, 0.0
        distance = math.hypot(pos[0] - home[0], pos[1] - home[1])
        t0, pct0 = first
        used, elapsed = pct0 - tm.battery_remaining_pct, now_s - t0
        if elapsed < b.rate_after_s or used < b.rate_after_pct:
            return 0.0, distance
        height = max(0.0, home[2] - pos[2])
        way_home_s = distance / b.return_speed_m_s + height / b.descent_m_s + b.landing_s
        return b.home_margin * way_home_s * used / elapsed, distance

    def _tracking(self, now_s: float, tm: Telemetry, commanded: State | None) -> Departure | None:
        b = self.bounds
        pos = tm.pos_ned_m
        if commanded is None or pos is None:
            self._off_since = None
            return None
        if now_s - tm.position_time_s > b.position_max_age_s:
            return None  # lost on the link: judged again when one comes
        cp, cv, v = commanded.pos_ned_m, commanded.vel_ned_m_s, tm.vel_ned_m_s
        off_h = math.hypot(pos[0] - cp[0], pos[1] - cp[1])
        off_v = abs(pos[2] - cp[2])
        off_vel = math.dist(v, cv)
        if off_h <= b.pos_h_m and off_v <= b.pos_v_m and off_vel <= b.vel_m_s:
            self._off_since = None
            return None
        self._off_since = now_s if self._off_since is None else self._off_since
        if now_s - self._off_since < b.sustain_s:
            return None
        return Departure(
            Fault.TRACKING,
            f"off the setpoint by {off_h:.1f} m across, {off_v:.1f} m up/down, "
            f"{off_vel:.1f} m/s for {b.sustain_s:g} s{_at_lean_limit(tm)}",
            RTL,
        )

    def _receiver(self, now_s: float) -> Departure | None:
        b = self.bounds
        if self._strikes >= b.clock_strikes:
            return Departure(
                Fault.RECEIVER_CLOCK,
                f"{self._strikes} ARVA readings stale or ahead of the vehicle's clock",
                RTL,
            )
        if self.last_reading_s is not None and now_s - self.last_reading_s > b.receiver_timeout_s:
            return Departure(
                Fault.RECEIVER_SILENT,
                f"no ARVA reading for {b.receiver_timeout_s:g} s",
                RTL,
            )
        return None


def _latest_text(tm: Telemetry, now_s: float, *starts: str) -> str | None:
    """The autopilot's most recent STATUSTEXT (within CRASH_TEXT_WITHIN_S) that begins with
    one of ``starts``."""
    for t, _, text in reversed(tm.statustexts):
        if now_s - t > CRASH_TEXT_WITHIN_S:
            return None
        if text.startswith(starts):
            return text
    return None


def disarm_text(tm: Telemetry, now_s: float) -> str | None:
    """The autopilot's recent "Disarming motors", if no "Arming motors" came after it.

    A vehicle disarmed in flight falls at once, and its next HEARTBEAT can be a second away:
    without this, the fall is named TOO_LOW and an RTL goes to a disarmed vehicle.
    """
    text = _latest_text(tm, now_s, "Disarming motors", "Arming motors")
    return text if text is not None and text.startswith("Disarming motors") else None


def crash_text(tm: Telemetry, now_s: float) -> str | None:
    """The autopilot's latest crash message, if it is recent."""
    return _latest_text(tm, now_s, "Crash:")
