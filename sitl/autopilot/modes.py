"""ArduCopter's flight-mode numbers and the MAVLink enums the autopilot answers with."""

from dataclasses import dataclass
from enum import IntEnum


class Mode(IntEnum):
    """ArduCopter custom_mode numbers (the values a HEARTBEAT carries)."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


FLYABLE = frozenset(
    {Mode.STABILIZE, Mode.ALT_HOLD, Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.LAND, Mode.POSHOLD}
    | {Mode.BRAKE, Mode.AUTO}
)
"""Modes this autopilot implements (the others are refused with a reason)."""
NEEDS_POSITION = frozenset(
    {Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.POSHOLD, Mode.BRAKE, Mode.AUTO}
)
ARMABLE = frozenset({Mode.STABILIZE, Mode.ALT_HOLD, Mode.GUIDED, Mode.LOITER, Mode.POSHOLD})
AUTOPILOT_MODES = frozenset({Mode.GUIDED, Mode.RTL, Mode.LAND, Mode.AUTO, Mode.BRAKE})
"""Modes where the autopilot, not a pilot, steers (MAV_MODE_FLAG_GUIDED_ENABLED)."""


class CommandResult(IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Severity(IntEnum):
    """MAV_SEVERITY values for STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class LandedState(IntEnum):
    """MAV_LANDED_STATE values."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Outcome:
    """The answer to a command: a MAV_RESULT and, for a refusal, the reason to announce."""

    result: CommandResult
    text: str | None = None

    @property
    def ok(self) -> bool:
        return self.result is CommandResult.ACCEPTED


ACCEPTED = Outcome(CommandResult.ACCEPTED)


def denied(text: str) -> Outcome:
    return Outcome(CommandResult.DENIED, text)
