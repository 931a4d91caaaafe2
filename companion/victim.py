"""A victim the mission has found: what the report, the take-over state and the display share."""

from dataclasses import dataclass

from avalanche import Geodetic
from companion.localise import VictimEstimate


@dataclass
class FoundVictim:
    """A located transmitter: its estimate, the seed's eq. 11 baseline, when (vehicle time)
    and where it was found, and whether the receiver has confirmed the mark."""

    id: int
    channel: int
    estimate: VictimEstimate
    baseline: VictimEstimate
    time_found_s: float
    geodetic: Geodetic
    marked: bool = False
