"""The search configuration (``search.yaml``): what the rescue team knows, parsed once.

:func:`load_search_config` reads the YAML file and :func:`parse_search_config` validates the
loaded document into a :class:`SearchConfig` of frozen dataclasses; code below this module
receives those objects, never raw dicts. Every dataclass validates itself in
``__post_init__``, so that code building one directly gets the same checks as the file. Every
refusal is a :class:`~avalanche.ConfigError` naming the dotted field
(``sensor.overlap_m: 100 must be less than 2·range_m (100)``).

Units: SI, written in every name (``_m``, ``_m_s``, ``_m_s2``, ``_m_s3``, ``_s``, ``_hz``,
``_deg``). Frames: the area's corners are local (north, east) metres from home, or WGS84
latitude/longitude; altitudes are AMSL metres; the pattern altitude is metres above the
terrain plane.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from avalanche import AreaSpec, ConfigError, parse_area, yamlfile
from companion.detection import MAX_PULSE_PERIOD_S, DetectionModel

__all__ = [
    "ApproachSpec",
    "AreaSpec",
    "Limits",
    "PatternSpec",
    "SearchConfig",
    "SensorSpec",
    "default_search_path",
    "load_search_config",
    "parse_search_config",
]

# ArduCopter streams guided setpoints at up to ~50 Hz; above 100 Hz MAVLink itself saturates.
MAX_CONTROL_RATE_HZ = 100.0
MIN_CONTROL_RATE_HZ = 2.0
"""The fewest setpoints a second: the vehicle flies each until the next, and the mission
takes one step a tick (at 0.001 Hz, one pre-flight check every 1,000 s, never airborne)."""
# A guard against typos such as `expected: 4000`.
MAX_EXPECTED_VICTIMS = 1000
# Avalanche victims are found down to about 5 m (deeper ones are rarely survivable, and beyond
# what any transceiver search plans for); a guard against centimetres typed as metres.
MAX_DEPTH_M = 10.0
TRACKING_SLACK_M = 1.0
"""How far from the planned line the vehicle may fly and still cover what the plan covers."""


def _require(ok: bool, field: str, reason: str) -> None:
    if not ok:
        raise ConfigError(field, reason)


def _positive(value: float, field: str) -> None:
    _require(value > 0.0, field, f"must be > 0, got {value:g}")


MAX_RANGE_M = 200.0
"""Avalanche transceivers hear 40-80 m: a range beyond this is a typing error."""
MAX_HEIGHT_M = 120.0
FLOOR_SIGMAS = 3.0
"""The floor keeps the vehicle this many of its height's 1-σ above the snow..."""
FLOOR_CLEARANCE_M = 0.5
"""... and this much more (the snow's own unevenness, the gusts' sag)."""
MAX_HEIGHT_SIGMA_M = 50.0
"""A height source worse than this cannot place a victim: a typing error."""
"""The usual legal ceiling for drones above ground."""
MAX_LENGTH_M = 500.0
"""Turn radius, fence margin: beyond this the pattern would leave any avalanche."""
LIMIT_MAX = {
    # ArduCopter's own parameter ranges (WPNAV_SPEED 20-2000 cm/s, WPNAV_SPEED_UP 10-1000,
    # WPNAV_SPEED_DN 10-500, WPNAV_ACCEL 50-500 cm/s², WPNAV_ACCEL_Z 50-500, PSC_JERK_XY 1-20
    # m/s³, PSC_JERK_Z 5-50): limits a real vehicle cannot be set to are refused.
    "speed_m_s": (20.0, "m/s"),
    "climb_m_s": (10.0, "m/s"),
    "descent_m_s": (5.0, "m/s"),
    "accel_m_s2": (5.0, "m/s²"),
    "vertical_accel_m_s2": (5.0, "m/s²"),
    "jerk_m_s3": (20.0, "m/s³"),
    "vertical_jerk_m_s3": (50.0, "m/s³"),
}
MAX_SPEED_M_S = LIMIT_MAX["speed_m_s"][0]
APPROACH_MAX = {
    "offset_to_plane_m": (MAX_HEIGHT_M, "m"),
    "speed_gain_per_s": (10.0, "/s"),
    "min_speed_m_s": (MAX_SPEED_M_S, "m/s"),
    "max_speed_m_s": (MAX_SPEED_M_S, "m/s"),
    "signal_hold_s": (60.0, "s"),
    "fine_search_half_width_m": (20.0, "m"),
    "fine_search_speed_m_s": (MAX_SPEED_M_S, "m/s"),
}


# ---------------------------------------------------------------------------------------------
# The configuration objects


@dataclass(frozen=True)
class SensorSpec:
    """The avalanche transceiver (ARVA) receiver's ranges, horizontal metres.

    ``range_m``: a transmitter is heard within this distance (seed eq. 2).
    ``overlap_m``: overlap of neighbouring search strips; line spacing = 2·range − overlap
    (seed eq. 1). ``None`` (the default): the spacing that guarantees detection of the
    deepest burial in any orientation (:mod:`companion.detection`). ``track_range_m``: from
    this distance the flux direction is tracked while the pattern continues.
    ``approach_range_m``: from this distance the pattern is left and the flux is followed.
    ``found_range_m``: at this distance the victim counts as found.
    """

    range_m: float = 50.0
    overlap_m: float | None = None
    track_range_m: float = 50.0
    approach_range_m: float = 35.0
    found_range_m: float = 2.5

    def __post_init__(self) -> None:
        _positive(self.range_m, "sensor.range_m")
        yamlfile.at_most(self.range_m, MAX_RANGE_M, "sensor.range_m", "m")
        if self.overlap_m is not None:
            overlap = self.overlap_m
            _require(overlap >= 0.0, "sensor.overlap_m", f"must be >= 0, got {overlap:g}")
            _require(
                overlap < 2.0 * self.range_m,
                "sensor.overlap_m",
                f"{overlap:g} must be less than 2·range_m ({2.0 * self.range_m:g}): "
                "the line spacing 2·range − overlap would not be positive",
            )
        _positive(self.track_range_m, "sensor.track_range_m")
        _require(
            self.track_range_m <= self.range_m,
            "sensor.track_range_m",
            f"{self.track_range_m:g} must not exceed range_m ({self.range_m:g}): "
            "nothing is heard beyond the range",
        )
        _positive(self.approach_range_m, "sensor.approach_range_m")
        _require(
            self.approach_range_m <= self.track_range_m,
            "sensor.approach_range_m",
            f"{self.approach_range_m:g} must not exceed track_range_m ({self.track_range_m:g})",
        )
        _positive(self.found_range_m, "sensor.found_range_m")
        _require(
            self.found_range_m < self.approach_range_m,
            "sensor.found_range_m",
            f"{self.found_range_m:g} must be less than approach_range_m "
            f"({self.approach_range_m:g})",
        )


MIN_STEP_M = 0.5
"""Finer than this, the plan of a large area has millions of waypoints (1e-300 m: no plan)."""
MAX_STEP_M = 50.0


@dataclass(frozen=True)
class PatternSpec:
    """The boustrophedon's shape.

    ``step_m``: waypoint spacing along the path, metres (the seed's ``stepSize``; also the
    trajectory planner's grid). ``altitude_m``: height above the terrain plane, metres.
    ``turn_radius_m``: radius of the arcs that replace the pattern's corners, metres.
    ``fence_margin_m``: the geofence is the area grown by this, metres.
    """

    step_m: float = 5.0
    altitude_m: float = 10.0
    turn_radius_m: float = 10.0
    fence_margin_m: float = 15.0

    def __post_init__(self) -> None:
        _require(
            MIN_STEP_M <= self.step_m <= MAX_STEP_M,
            "pattern.step_m",
            f"{self.step_m:g} outside {MIN_STEP_M:g}..{MAX_STEP_M:g} m",
        )
        _positive(self.altitude_m, "pattern.altitude_m")
        yamlfile.at_most(self.altitude_m, MAX_HEIGHT_M, "pattern.altitude_m", "m")
        _positive(self.turn_radius_m, "pattern.turn_radius_m")
        yamlfile.at_most(self.turn_radius_m, MAX_LENGTH_M, "pattern.turn_radius_m", "m")
        _positive(self.fence_margin_m, "pattern.fence_margin_m")
        yamlfile.at_most(self.fence_margin_m, MAX_LENGTH_M, "pattern.fence_margin_m", "m")


@dataclass(frozen=True)
class Limits:
    """Kinematic limits, ArduPilot style: the horizontal norm and the vertical separately.

    ``speed_m_s``: horizontal speed (WPNAV_SPEED); ``climb_m_s`` / ``descent_m_s``: up and down
    speed (WPNAV_SPEED_UP / _DN); ``accel_m_s2``: horizontal acceleration norm (WPNAV_ACCEL);
    ``vertical_accel_m_s2``: |vertical acceleration| (WPNAV_ACCEL_Z); ``jerk_m_s3`` /
    ``vertical_jerk_m_s3``: horizontal jerk norm and |vertical jerk| (PSC_JERK_XY / _Z).
    """

    speed_m_s: float = 5.0
    climb_m_s: float = 2.5
    descent_m_s: float = 1.5
    accel_m_s2: float = 2.0
    vertical_accel_m_s2: float = 1.0
    jerk_m_s3: float = 4.0
    vertical_jerk_m_s3: float = 2.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _positive(getattr(self, f.name), f"limits.{f.name}")
            high, unit = LIMIT_MAX[f.name]
            yamlfile.at_most(getattr(self, f.name), high, f"limits.{f.name}", unit)


@dataclass(frozen=True)
class ApproachSpec:
    """The approach to a heard victim (seed §VII, eq. 8–10).

    ``offset_to_plane_m``: never closer to the terrain plane than this, metres (eq. 10).
    Approach speed = clip(``speed_gain_per_s`` · distance, ``min_speed_m_s``,
    ``max_speed_m_s``) (eq. 8: distance/5 with the distance in metres). ``signal_hold_s``: a
    lost signal is bridged with the last reliable reading this long, seconds: at least two
    pulse periods of the slowest transmitter the standard allows, so that one missed pulse
    does not end an approach.
    ``fine_search_half_width_m`` / ``fine_search_speed_m_s``: the final bracketing search for
    the strongest reading at constant height: half its width in metres, its speed in m/s.
    """

    offset_to_plane_m: float = 1.5
    speed_gain_per_s: float = 0.2
    min_speed_m_s: float = 0.5
    max_speed_m_s: float = 2.0
    signal_hold_s: float = 4.0
    fine_search_half_width_m: float = 3.0
    fine_search_speed_m_s: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _positive(getattr(self, f.name), f"approach.{f.name}")
            high, unit = APPROACH_MAX[f.name]
            yamlfile.at_most(getattr(self, f.name), high, f"approach.{f.name}", unit)
        hold = 2.0 * MAX_PULSE_PERIOD_S
        _require(
            self.signal_hold_s > hold,
            "approach.signal_hold_s",
            f"{self.signal_hold_s:g} must exceed {hold:g} s (two pulses of the slowest "
            f"transmitter, {MAX_PULSE_PERIOD_S:g} s): one missed pulse would end an approach",
        )
        _require(
            self.min_speed_m_s <= self.max_speed_m_s,
            "approach.min_speed_m_s",
            f"{self.min_speed_m_s:g} must not exceed max_speed_m_s ({self.max_speed_m_s:g})",
        )

    def speed_m_s(self, distance_m: float) -> float:
        """Approach speed at an estimated distance to the victim, m/s (seed eq. 8)."""
        return min(max(self.speed_gain_per_s * distance_m, self.min_speed_m_s), self.max_speed_m_s)


@dataclass(frozen=True)
class SearchConfig:
    """The whole search configuration; cross-section rules are checked here.

    ``expected_victims``: the mission ends once this many are found (0: search the whole
    area). ``control_rate_hz``: setpoint rate, Hz. ``takeoff_alt_m``: take-off height above
    home, metres.
    """

    area: AreaSpec
    sensor: SensorSpec = SensorSpec()
    pattern: PatternSpec = PatternSpec()
    limits: Limits = Limits()
    approach: ApproachSpec = ApproachSpec()
    expected_victims: int = 4
    max_depth_m: float = 2.5
    control_rate_hz: float = 25.0
    takeoff_alt_m: float = 10.0
    height_sigma_m: float = 0.3

    @property
    def floor_offset_m(self) -> float:
        """How far above the terrain plane the vehicle stays (seed eq. 9–10), metres: the
        configured offset, or more where the vehicle's height is less sure than that allows
        (:data:`FLOOR_SIGMAS` of ``height_sigma_m`` and :data:`FLOOR_CLEARANCE_M` of air)."""
        return max(
            self.approach.offset_to_plane_m,
            FLOOR_SIGMAS * self.height_sigma_m + FLOOR_CLEARANCE_M,
        )

    def __post_init__(self) -> None:
        _require(
            not isinstance(self.expected_victims, bool)
            and isinstance(self.expected_victims, int)
            and 0 <= self.expected_victims <= MAX_EXPECTED_VICTIMS,
            "victims.expected",
            f"must be a whole number in [0, {MAX_EXPECTED_VICTIMS}], got {self.expected_victims!r}",
        )
        _require(
            MIN_CONTROL_RATE_HZ <= self.control_rate_hz <= MAX_CONTROL_RATE_HZ,
            "control.rate_hz",
            f"must be in [{MIN_CONTROL_RATE_HZ:g}, {MAX_CONTROL_RATE_HZ:g}] Hz, "
            f"got {self.control_rate_hz:g}",
        )
        _positive(self.takeoff_alt_m, "takeoff.altitude_m")
        yamlfile.at_most(self.takeoff_alt_m, MAX_HEIGHT_M, "takeoff.altitude_m", "m")
        _positive(self.height_sigma_m, "navigation.height_sigma_m")
        yamlfile.at_most(self.height_sigma_m, MAX_HEIGHT_SIGMA_M, "navigation.height_sigma_m", "m")
        _require(
            0.0 <= self.max_depth_m <= MAX_DEPTH_M,
            "victims.max_depth_m",
            f"must be in [0, {MAX_DEPTH_M:g}] m, got {self.max_depth_m:g}",
        )
        sensor, pattern = self.sensor, self.pattern
        _require(
            pattern.altitude_m < sensor.range_m,
            "pattern.altitude_m",
            f"{pattern.altitude_m:g} must be below sensor.range_m ({sensor.range_m:g}): "
            "nothing on the ground would be in range",
        )
        if sensor.overlap_m is not None:
            # The receiver hears a slant range: at height h a line covers a ground swath of
            # 2·sqrt(range² − h²); wider spacing leaves unsearched stripes between the lines.
            swath = 2.0 * math.sqrt(sensor.range_m**2 - pattern.altitude_m**2)
            _require(
                self.line_spacing_m <= swath,
                "sensor.overlap_m",
                f"{sensor.overlap_m:g} is too small: line spacing 2·range − overlap = "
                f"{self.line_spacing_m:g} m exceeds the ground swath {swath:.2f} m at "
                f"pattern.altitude_m {pattern.altitude_m:g} (overlap must be >= "
                f"{2.0 * sensor.range_m - swath:.2f})",
            )
        else:
            _require(
                self.coverage_radius_m >= 2.0 * TRACKING_SLACK_M,
                "pattern.altitude_m",
                f"{pattern.altitude_m:g}: a burial of victims.max_depth_m {self.max_depth_m:g} "
                "is not sure to be heard from this height at any line spacing; fly lower or "
                "set sensor.overlap_m",
            )
        _require(
            self.approach.offset_to_plane_m < pattern.altitude_m,
            "approach.offset_to_plane_m",
            f"{self.approach.offset_to_plane_m:g} must be below pattern.altitude_m "
            f"({pattern.altitude_m:g}): the approach descends from the pattern",
        )
        for name in ("max_speed_m_s", "fine_search_speed_m_s"):
            value = getattr(self.approach, name)
            _require(
                value <= self.limits.speed_m_s,
                f"approach.{name}",
                f"{value:g} exceeds limits.speed_m_s ({self.limits.speed_m_s:g})",
            )

    @property
    def detection(self) -> DetectionModel:
        """The receiver's guaranteed detection for this search (:mod:`companion.detection`)."""
        return DetectionModel(
            range_m=self.sensor.range_m,
            approach_range_m=self.sensor.approach_range_m,
            max_depth_m=self.max_depth_m,
            speed_m_s=self.limits.speed_m_s,
        )

    @property
    def coverage_radius_m(self) -> float:
        """How far either side of a line at the pattern's height a burial is sure to be heard.

        For any height within :data:`TRACKING_SLACK_M` of the pattern's: the vehicle flies it
        within that.
        """
        h = self.pattern.altitude_m
        return self.detection.radius_m(h - TRACKING_SLACK_M, h + TRACKING_SLACK_M)

    @property
    def line_spacing_m(self) -> float:
        """Distance between neighbouring pattern lines, metres.

        2·range − overlap (seed eq. 1) when ``sensor.overlap_m`` is set; otherwise twice the
        detection radius less a tracking slack either side, so that the pattern, flown within
        :data:`TRACKING_SLACK_M`, leaves no point of the area where a burial could be missed.
        """
        if self.sensor.overlap_m is not None:
            return 2.0 * self.sensor.range_m - self.sensor.overlap_m
        return 2.0 * (self.coverage_radius_m - TRACKING_SLACK_M)

    @property
    def setpoint_period_s(self) -> float:
        """Time between two setpoints, seconds (1 / control rate)."""
        return 1.0 / self.control_rate_hz


# ---------------------------------------------------------------------------------------------
# Parsing: raw YAML -> SearchConfig


def default_search_path() -> pathlib.Path:
    """``<repo>/configs/search.yaml``, found from this file's location."""
    return pathlib.Path(__file__).resolve().parent.parent / "configs" / "search.yaml"


def load_search_config(path: pathlib.Path | None = None) -> SearchConfig:
    """Read and validate a search file (``None``: :func:`default_search_path`).

    Raises:
        ConfigError: the file is missing, unreadable, not YAML, or a value is refused.
    """
    path = default_search_path() if path is None else pathlib.Path(path)
    data = yamlfile.load_yaml(path)
    return parse_search_config(data, source=str(path))


_Section = TypeVar("_Section", SensorSpec, PatternSpec, Limits, ApproachSpec)


def _parse_section(value: object, name: str, cls: type[_Section]) -> _Section:
    keys = tuple(f.name for f in dataclasses.fields(cls))
    section = yamlfile.mapping(value, name, keys, null_is_empty=True)
    return cls(**{key: yamlfile.number(section[key], f"{name}.{key}") for key in section})


def _single(value: object, name: str, key: str) -> object | None:
    """The one value of a one-key section (``victims: {expected: 4}``), or None if absent."""
    section = yamlfile.mapping(value, name, (key,), null_is_empty=True)
    return section.get(key)


def parse_search_config(data: object, source: str = "search.yaml") -> SearchConfig:
    """Validate an already-loaded YAML document (see ``configs/search.yaml``) into a config.

    Sections: ``area`` (required), ``sensor``, ``pattern``, ``limits``, ``approach``,
    ``victims: {expected, max_depth_m}``, ``control: {rate_hz}``, ``takeoff: {altitude_m}``,
    ``navigation: {height_sigma_m}``;
    an absent section or key takes the documented default.

    Raises:
        ConfigError: naming the dotted field (``sensor.overlap_m``) and the reason; ``source``
            names the document itself when it is empty or not a mapping.
    """
    sections = (
        "area",
        "sensor",
        "pattern",
        "limits",
        "approach",
        "victims",
        "control",
        "takeoff",
        "navigation",
    )
    if data is None:
        raise ConfigError(source, f"empty: expected the sections {', '.join(sections)}")
    if not isinstance(data, Mapping):
        raise ConfigError(source, f"expected a mapping of {', '.join(sections)}, got {data!r}")
    top = yamlfile.mapping(data, "", sections, null_is_empty=True)
    if "area" not in top:
        raise ConfigError("area", "missing: give corners_ne_m or corners_latlon_deg")
    kwargs: dict[str, Any] = {
        "area": parse_area(top["area"]),
        "sensor": _parse_section(top.get("sensor"), "sensor", SensorSpec),
        "pattern": _parse_section(top.get("pattern"), "pattern", PatternSpec),
        "limits": _parse_section(top.get("limits"), "limits", Limits),
        "approach": _parse_section(top.get("approach"), "approach", ApproachSpec),
    }
    victims = yamlfile.mapping(
        top.get("victims"), "victims", ("expected", "max_depth_m"), null_is_empty=True
    )
    if "max_depth_m" in victims:
        kwargs["max_depth_m"] = yamlfile.number(victims["max_depth_m"], "victims.max_depth_m")
    expected = victims.get("expected")
    if expected is not None:
        if isinstance(expected, bool) or not isinstance(expected, int):
            raise ConfigError("victims.expected", f"expected a whole number, got {expected!r}")
        kwargs["expected_victims"] = expected
    rate = _single(top.get("control"), "control", "rate_hz")
    if rate is not None:
        kwargs["control_rate_hz"] = yamlfile.number(rate, "control.rate_hz")
    takeoff = _single(top.get("takeoff"), "takeoff", "altitude_m")
    if takeoff is not None:
        kwargs["takeoff_alt_m"] = yamlfile.number(takeoff, "takeoff.altitude_m")
    height_sigma = _single(top.get("navigation"), "navigation", "height_sigma_m")
    if height_sigma is not None:
        kwargs["height_sigma_m"] = yamlfile.number(height_sigma, "navigation.height_sigma_m")
    return SearchConfig(**kwargs)
