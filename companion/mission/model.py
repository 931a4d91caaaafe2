"""The mission's bounds and records: its phases, what it knows of victims, contacts and
approaches, and what it keeps for the report."""

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from avalanche import Geodetic, Parallelogram, TerrainPlane
from companion.coverage import Pattern
from companion.localise import VictimEstimate
from companion.trajectory import PathTrajectory, SetpointGenerator
from companion.vehicle import ArvaReading

Vec3 = tuple[float, float, float]

HEALTHY_TIMEOUT_S = 60.0
ARM_TIMEOUT_S = 30.0
TAKEOFF_TOLERANCE_M = 0.5
TAKEOFF_TIMEOUT_S = 60.0
TAKEOFF_EVIDENCE_S = 4.0
"""A refused take-off retry is believed if the vehicle has not risen this long after arming."""
TAKEOFF_RISING_M = 0.3
TAKEOFF_RISING_M_S = 0.2
"""Higher above home than this, or climbing faster: the vehicle is taking off."""
STALL_READINGS = 4
"""At the terrain offset, this many readings without getting closer end the approach."""
STALL_PROGRESS_M = 0.15
STALL_MAX_DISTANCE_M = 8.0
MAX_APPROACH_S = 180.0
MAX_FINE_SEARCH_S = 90.0
WAYPOINT_REACHED_M = 0.25
FLOOR_GAIN_PER_S = 1.0
FLOOR_ACCEL_SHARE = 0.5
"""The share of the vertical acceleration limit a descent may need to stop at the floor: the
rest is for the jerk-limited setpoints and the vehicle's lag."""
PROGRESS_PERIOD_S = 30.0
"""How often the coverage shown on the progress bar is measured, vehicle seconds."""
TAKEOVER_HEIGHT_M = 1.0
"""Armed and this high above home (or IN_AIR): a vehicle already flying, to take over."""
DEFAULT_GUID_TIMEOUT_S = 3.0
"""ArduCopter's GUID_TIMEOUT, until the vehicle's own parameter is known."""
SNOW_CLEARANCE_M = 1.0
"""A stalled stream's feed-forward, flown for GUID_TIMEOUT and braked, stays this far above
the snow: above the supervision's TOO_LOW bound (0.75 m), so that the flight can go on when
the stream comes back."""
NEAR_FLOOR_M = 2.0
"""Within this above the floor, the downward feed-forward of the setpoints tapers to zero."""
MARK_TIMEOUT_S = 5.0
PASSING_MARGIN_M = 2.0
PASSING_SHARE = 0.05
"""A tracked signal farther than its closest reading by this (and the margin): passing by."""
FLUX_ARROW_SPACING_M = 4.0
"""The plot's flux arrows: at most one per this much flown distance."""
COARSE_FIT_READINGS = 4
COARSE_FIT_WINDOW = 30
"""The most recent readings a fit during the approach uses (the nearest, and bounded cost)."""
MAX_APPROACHES = 3
"""Approaches to one transmitter before it is given up, unless it is heard closer than any of
them came (``Contact.approachable``)."""
CLOSER_THAN_TRIED_M = 5.0
CLOSER_THAN_TRIED_SHARE = 0.2
"""Heard this much closer (and this share) than any approach came: new evidence, approached
again whatever the count."""
RETRY_AFTER_S = 20.0
"""An abandoned approach is tried again, at the earliest this long after."""
ABORT_WAIT_S = 600.0
"""After a fault, how long the mission waits for the vehicle to disarm (an RTL from afar)."""
HOLES_MIN_BATTERY_PCT = 30
"""Holes are flown only with at least this much battery left (or none reported)."""
TAKEOFF_MIN_BATTERY_PCT = 40
"""A search does not start with less: the reserve (20 %) and a search's worth above it."""
HOLE_PASS_EXTENSION_M = 10.0
"""A pass through a hole starts and ends this far beyond it."""
BY_FIT_MAX_UNCERTAINTY_M = 3.0
"""A dipole fit this good (1-σ) may lead the approach where the flux cannot."""
BY_FIT_SILENCE_S = 30.0
"""How long, beyond the signal hold, the approach may fly by the fit without a reading."""
FINE_RANGE_M = 5.0
LINK_STALE_S = 2.0
"""No position from the vehicle for this long (vehicle time): the link is out, the mission
holds. Positions come at 4 Hz: at 30 % loss, eight in a row are lost once in 15,000."""
LINK_LOST_S = 30.0
"""No position for this long: the link is lost (LINK_LOST, RTL asked for, ABORTED_LINK)."""


class Phase(Enum):
    CONNECT = "connect"
    WAIT_HEALTHY = "wait-healthy"
    SET_GUIDED = "set-guided"
    ARM = "arm"
    TAKEOFF = "takeoff"
    TRANSIT = "transit"
    SEARCH = "search"
    APPROACH = "approach"
    FINE_SEARCH = "fine-search"
    MARK = "mark"
    REJOIN = "rejoin"
    ASSESS = "assess"
    HOLES = "holes"
    RETURN = "return"
    LAND = "land"
    DONE = "done"
    ABORTED = "aborted"


GROUND_PHASES = (Phase.CONNECT, Phase.WAIT_HEALTHY, Phase.SET_GUIDED, Phase.ARM)
FLYING_PHASES = (
    Phase.TRANSIT,
    Phase.SEARCH,
    Phase.APPROACH,
    Phase.FINE_SEARCH,
    Phase.MARK,
    Phase.REJOIN,
    Phase.ASSESS,
    Phase.HOLES,
    Phase.RETURN,
)


@dataclass
class Contact:
    """A transmitter heard but not yet found."""

    channel: int
    last: ArvaReading
    last_m: float
    """Full-field distance of the latest reading."""
    closest_m: float
    approaches: int = 0
    retry_after_s: float = -math.inf
    """Not approached again before this vehicle time (after an abandoned approach)."""
    tried_m: float = math.inf
    """The closest any approach to it came (full-field distance), abandoned or turned to
    another transmitter."""

    def approachable(self) -> bool:
        """Not given up on: fewer than ``MAX_APPROACHES`` tried, or heard now well closer than
        any of them came. Two approaches begun at the edge of range, where the coarse signal
        comes and goes, must not leave a transmitter passed at 13 m unapproached."""
        closer = self.tried_m - max(CLOSER_THAN_TRIED_M, CLOSER_THAN_TRIED_SHARE * self.tried_m)
        return self.approaches < MAX_APPROACHES or self.last_m < closer


@dataclass
class Approach:
    """The state of one flux-following approach."""

    channel: int
    started_s: float
    direction: Vec3 | None = None
    """The flux axis with its chosen sign (NED, unit) at the latest reading."""
    last_reading_s: float = 0.0
    last_distance_m: float = math.inf
    """Full-field distance of the latest reading."""
    best_m: float = math.inf
    guess: VictimEstimate | None = None
    """Where the readings so far put the transmitter (a dipole fit)."""
    by_fit: bool = False
    """Flying toward ``guess`` because following the flux makes no progress."""
    readings_without_progress: int = 0
    fine_points: list[tuple[float, float]] = field(default_factory=list)
    fine_height_d: float = 0.0
    fine_started_s: float = 0.0
    fine_centring: bool = False
    """The fine search waits for the fit that centres it."""


@dataclass(frozen=True)
class Site:
    """Where the mission flies, known once the vehicle reports its home.

    ``origin`` is the geodetic point of the local NED frame every position is given in.
    """

    origin: Geodetic
    area: Parallelogram
    terrain: TerrainPlane


@dataclass(frozen=True)
class Plan:
    """The search pattern, its timing, and the setpoint generator that flies them."""

    pattern: Pattern
    trajectory: PathTrajectory
    gen: SetpointGenerator


@dataclass
class MissionRecord:
    """What happened, for the report and the plot."""

    transitions: list[tuple[float, str, str, str]] = field(default_factory=list)
    track: list[tuple[float, float, float, float]] = field(default_factory=list)
    """(t, n, e, d) of the vehicle as it reported itself, one per tick in flight."""
    listening: list[bool] = field(default_factory=list)
    """Per track sample: the receiver had delivered a reading in the last LISTEN_S."""
    link_outages: list[tuple[float, float]] = field(default_factory=list)
    """(from, to) vehicle seconds the vehicle was not heard (to: NaN while it lasts)."""
    flux: list[tuple[float, float, float, float, float, int]] = field(default_factory=list)
    """(n, e, flux_n, flux_e, distance, channel) where a signal was tracked."""
    readings: dict[int, list[ArvaReading]] = field(default_factory=dict)
    origin_before: Geodetic | None = None
    """A resumed search's: the frame's origin its earlier flight took (from its logs)."""
    _arrays: tuple[np.ndarray, np.ndarray] = field(
        default_factory=lambda: (np.zeros((0, 4)), np.zeros(0, dtype=bool)),
        init=False,
        repr=False,
        compare=False,
    )

    def track_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The track (k×4) and its listening flags as arrays, for the coverage.

        Converted a piece at a time: a whole track of 15,000 samples costs 7 ms to convert,
        two control periods of a paced flight at 10x; the samples since the last call cost a
        few hundredths of that. The values are those of a conversion of the whole list.
        """
        track, listening = self._arrays
        k = len(self.track)
        if len(track) > k or len(self.listening) != k:
            track, listening = self._arrays = (np.zeros((0, 4)), np.zeros(0, dtype=bool))
        if len(track) < k:
            new = np.asarray(self.track[len(track) :], dtype=float).reshape(-1, 4)
            flags = np.asarray(self.listening[len(listening) : k], dtype=bool)
            track, listening = self._arrays = (
                np.concatenate([track, new]),
                np.concatenate([listening, flags]),
            )
        return track, listening
