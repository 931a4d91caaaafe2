"""How a mission ended, why, and the exit code that says so.

Only two outcomes are successes, and only when they are true: ALL_FOUND (every expected victim
located and marked) and AREA_COVERED (the flown track left no hole where a burial could have
been missed). Everything else names what happened, with a :class:`Fault` when the vehicle, the
receiver or the link departed from what the mission expects, and exits non-zero.
"""

from enum import Enum


class Outcome(Enum):
    """How a mission ended (report.json's ``outcome``)."""

    ALL_FOUND = "ALL_FOUND"
    AREA_COVERED = "AREA_COVERED"
    INCOMPLETE = "INCOMPLETE"
    """The search ended with holes left (listed in the report)."""
    INTERRUPTED = "INTERRUPTED"
    """The user stopped it (SIGINT, SIGTERM)."""
    ABORTED_FAILSAFE = "ABORTED_FAILSAFE"
    """The vehicle or the receiver did not do what the mission needs (see the fault)."""
    ABORTED_LINK = "ABORTED_LINK"
    ERROR = "ERROR"

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self]

    @property
    def success(self) -> bool:
        return self.exit_code == 0


EXIT_CODES = {
    Outcome.ALL_FOUND: 0,
    Outcome.AREA_COVERED: 0,
    Outcome.ERROR: 1,
    # 2 is a usage error: a bad flag or file, refused before anything flew.
    Outcome.INCOMPLETE: 3,
    Outcome.ABORTED_FAILSAFE: 4,
    Outcome.ABORTED_LINK: 5,
    Outcome.INTERRUPTED: 130,
}


class Fault(Enum):
    """What went wrong, when something did (report.json's ``fault``)."""

    VEHICLE_DISARMED = "VEHICLE_DISARMED"
    """The vehicle disarmed in flight (a force-disarm, a crash, an autopilot's own decision)."""
    VEHICLE_CRASHED = "VEHICLE_CRASHED"
    """The autopilot's crash check disarmed it ("Crash: Disarming: ...")."""
    VEHICLE_LANDED = "VEHICLE_LANDED"
    """The vehicle reported itself on the ground in the middle of the search."""
    MODE_CHANGED = "MODE_CHANGED"
    """The vehicle left GUIDED: a pilot or the autopilot's own failsafe has it."""
    TRACKING = "TRACKING"
    """The vehicle is not where (or not as fast as) it was told to be."""
    BATTERY_LOW = "BATTERY_LOW"
    """The battery fell to the reserve kept for the way home."""
    TOO_LOW = "TOO_LOW"
    """The vehicle came closer to the snow than the terrain offset allows."""
    RECEIVER_SILENT = "RECEIVER_SILENT"
    """No reading delivered for too long: the receiver is gone."""
    RECEIVER_CLOCK = "RECEIVER_CLOCK"
    """Readings arrive stale or stamped on a clock the companion cannot map."""
    WRONG_VEHICLE = "WRONG_VEHICLE"
    """A take-over's saved search was flown by another vehicle, or by this one before it was
    restarted: its saved times are another clock's, its victims perhaps another world's."""
    LINK_LOST = "LINK_LOST"
    MISSION_FAULT = "MISSION_FAULT"
    """A fault in the companion's own logic (an exception): the vehicle is sent home."""
    USER_STOP = "USER_STOP"
