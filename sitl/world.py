"""The avalanche world (ground truth): area, terrain, buried transmitters, weather, GPS noise.

``world.yaml`` is parsed once, at the edge, into a :class:`WorldConfig` (what the file says);
:func:`build_world` then draws one run's :class:`World` from the run's seeded generator
(transmitters placed, oriented and buried). Only the simulator reads this; the companion sees
the truth only after landing, through the file :func:`write_truth` publishes.

Frames: local NED metres from home (down positive), the same frame as MAVLink's
LOCAL_POSITION_NED. Altitudes are AMSL metres.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import pathlib
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from avalanche import (
    ConfigError,
    Geodetic,
    Parallelogram,
    TerrainPlane,
    geodetic_from_ned,
    parse_area,
    yamlfile,
)

__all__ = [
    "REALISM",
    "ArvaSettings",
    "EstimatorNoise",
    "ExplicitTransmitter",
    "GpsNoise",
    "Transmitter",
    "Wind",
    "World",
    "WorldConfig",
    "build_world",
    "default_world_path",
    "load_world_config",
    "parse_world_config",
    "truth_dict",
    "write_truth",
]

Vec3 = tuple[float, float, float]

# EN 300 718: a transmitter pulses every 0.9 ± 0.4 s.
PULSE_PERIOD_NOMINAL_S = 0.9
PULSE_PERIOD_TOLERANCE_S = 0.4
PERIOD_MIN_S = PULSE_PERIOD_NOMINAL_S - PULSE_PERIOD_TOLERANCE_S
PERIOD_MAX_S = PULSE_PERIOD_NOMINAL_S + PULSE_PERIOD_TOLERANCE_S
# How far home.alt_m may sit off the terrain plane: the vehicle starts on the ground.
HOME_ON_PLANE_TOLERANCE_M = 1.0
# A guard against typos such as `count: 40000`, which would only waste the run.
MAX_TRANSMITTERS = 1000
# Tolerances of the World invariants (floating-point noise, not physics).
_UNIT_TOLERANCE = 1e-6
_DOWN_TOLERANCE_M = 1e-6


# ---------------------------------------------------------------------------------------------
# Settings: each validates itself, so that code building them directly gets the same checks.


ARVA_MAX = {
    # Transceivers hear 40-80 m; the rest are guards against typing errors.
    "range_m": (200.0, "m"),
    "kappa_eq": (100.0, ""),
    "noise_floor_range_m": (1000.0, "m"),
    "relative_noise": (1.0, ""),
    "no_signal_period_s": (60.0, "s"),
    "moment_spread": (0.5, ""),
    "antenna_noise": (1.0, ""),
    "gain_error": (0.5, ""),
    "misalignment_deg": (20.0, "deg"),
    "current_noise_a": (1000.0, "A"),
}
ARVA_INFINITE = ("noise_floor_range_m", "current_noise_a")
"""The receiver settings that take ``.inf`` (none)."""
MAX_WIND_M_S = 30.0
"""SIM_WIND_SPD's range, as the autopilot's parameter takes it."""
MAX_GUST_M_S = 10.0
"""SIM_WIND_TURB's range."""
MAX_GPS_ERROR_M = 100.0
"""Beyond this GPS_RAW_INT's accuracy fields (mm, 32 bits) and any real receiver give up."""
MAX_TAU_S = 3600.0
MAX_GPS_LATENCY_S = 1.0
MAX_ATTITUDE_ERROR_DEG = 10.0
MAX_HEADING_ERROR_DEG = 45.0
MAX_VELOCITY_ERROR_M_S = 5.0
MAX_BURIAL_M = 10.0
"""As the search config's victims.max_depth_m: deeper is a typing error."""


def _require(ok: bool, field_name: str, reason: str) -> None:
    if not ok:
        raise ConfigError(field_name, reason)


@dataclass(frozen=True)
class ArvaSettings:
    """The ARVA receiver model (seed eq. 2, 6, 7) and its noise.

    Attributes:
        range_m: no signal when the estimated distance exceeds this (eq. 2), metres.
        fine_range_m: below this estimated distance the fine phase (eq. 7, all three antennas)
            applies; between it and ``range_m`` the coarse phase (eq. 6, the two horizontal
            body antennas), metres.
        kappa_eq: the manufacturer's distance constant κ_eq (dimensionless, for |m| = 1 A·m²).
        noise_floor_range_m: the noise floor equals the equatorial field strength of a
            1 A·m² transmitter at this range, metres (``math.inf``: no floor).
        relative_noise: 1-sigma relative noise of each reading's field strength.
        no_signal_period_s: a "no signal" reading is published at most this often, seconds.

    The receiver's imperfections, which the companion is not told (defaults: the ``realistic``
    profile, see :data:`REALISM`; ``ideal`` has none of them):

    Attributes:
        moment_spread: 1-sigma relative spread of the transmitters' magnetic moment, drawn per
            transmitter: its distances read ``(1 + spread)^(1/3)`` short and it is heard
            that much farther (the spread of κ and of the range between transceivers).
        antenna_noise: 1-sigma noise of each antenna's reading relative to the field's
            strength, drawn per antenna and pulse (so the flux direction is noisy, by about
            this many radians per axis, not only the strength).
        gain_error: 1-sigma relative gain error of each antenna, fixed per receiver unit.
        misalignment_deg: 1-sigma misalignment of the antenna triad with the body axes about
            each axis, degrees, fixed per receiver unit.
        current_noise_a: the noise floor's amplitude grows as ``1 + I / current_noise_a`` with
            the motors' current I (electromagnetic interference), amperes (``.inf``: none).
    """

    range_m: float = 50.0
    fine_range_m: float = 5.0
    kappa_eq: float = 1.542
    noise_floor_range_m: float = 80.0
    relative_noise: float = 0.05
    no_signal_period_s: float = 1.0
    moment_spread: float = 0.1
    antenna_noise: float = 0.03
    gain_error: float = 0.02
    misalignment_deg: float = 1.0
    current_noise_a: float = 40.0

    def __post_init__(self) -> None:
        for name in ("range_m", "fine_range_m", "kappa_eq", "no_signal_period_s"):
            value = getattr(self, name)
            _require(
                math.isfinite(value) and value > 0, f"arva.{name}", f"must be > 0, got {value}"
            )
        floor = self.noise_floor_range_m
        _require(
            not math.isnan(floor) and floor > 0,
            "arva.noise_floor_range_m",
            f"must be > 0 (.inf for no floor), got {floor}",
        )
        _require(
            self.fine_range_m < self.range_m,
            "arva.fine_range_m",
            f"must be below range_m ({self.range_m} m), got {self.fine_range_m} m",
        )
        for name in (
            "relative_noise",
            "moment_spread",
            "antenna_noise",
            "gain_error",
            "misalignment_deg",
        ):
            value = getattr(self, name)
            _require(
                math.isfinite(value) and value >= 0, f"arva.{name}", f"must be >= 0, got {value}"
            )
        _require(
            not math.isnan(self.current_noise_a) and self.current_noise_a > 0,
            "arva.current_noise_a",
            f"must be > 0 (.inf for none), got {self.current_noise_a}",
        )
        for name, (high, unit) in ARVA_MAX.items():
            value = getattr(self, name)
            if not (name in ARVA_INFINITE and math.isinf(value)):  # .inf: none
                yamlfile.at_most(value, high, f"arva.{name}", unit)


@dataclass(frozen=True)
class Wind:
    """Mean wind and gusts. Defaults: the ``realistic`` profile (see :data:`REALISM`).

    Attributes:
        speed_m_s: mean wind speed, m/s.
        from_deg: direction the wind blows from, degrees clockwise from true north.
        gust_m_s: 1-sigma gust speed about the mean, m/s.
        gust_tau_s: correlation time of the gusts (first-order Gauss–Markov), seconds.
    """

    speed_m_s: float = 3.0
    from_deg: float = 270.0
    gust_m_s: float = 1.0
    gust_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "gust_m_s"):
            value = getattr(self, name)
            _require(
                math.isfinite(value) and value >= 0, f"wind.{name}", f"must be >= 0, got {value}"
            )
        _require(
            math.isfinite(self.from_deg), "wind.from_deg", f"must be finite, got {self.from_deg}"
        )
        _require(
            math.isfinite(self.gust_tau_s) and self.gust_tau_s > 0,
            "wind.gust_tau_s",
            f"must be > 0, got {self.gust_tau_s}",
        )
        yamlfile.at_most(self.speed_m_s, MAX_WIND_M_S, "wind.speed_m_s", "m/s")
        yamlfile.at_most(self.gust_m_s, MAX_GUST_M_S, "wind.gust_m_s", "m/s")
        yamlfile.at_most(self.gust_tau_s, MAX_TAU_S, "wind.gust_tau_s", "s")


@dataclass(frozen=True)
class GpsNoise:
    """GNSS position error: a first-order Gauss–Markov wander per axis, and the fix's age.

    Defaults: the ``realistic`` profile (see :data:`REALISM`).

    Attributes:
        horizontal_m: 1-sigma of the north and east wander, metres (GPS_RAW_INT's h_acc).
        vertical_m: 1-sigma of the down wander, metres (v_acc).
        tau_s: correlation time of the wander, seconds.
        latency_s: age of the fix GPS_RAW_INT reports, seconds.
    """

    horizontal_m: float = 0.8
    vertical_m: float = 1.5
    tau_s: float = 120.0
    latency_s: float = 0.2

    def __post_init__(self) -> None:
        for name in ("horizontal_m", "vertical_m"):
            value = getattr(self, name)
            _require(
                math.isfinite(value) and value >= 0, f"gps.{name}", f"must be >= 0, got {value}"
            )
        _require(
            math.isfinite(self.tau_s) and self.tau_s > 0,
            "gps.tau_s",
            f"must be > 0, got {self.tau_s}",
        )
        _require(
            math.isfinite(self.latency_s) and 0.0 <= self.latency_s <= MAX_GPS_LATENCY_S,
            "gps.latency_s",
            f"must be in [0, {MAX_GPS_LATENCY_S:g}] s, got {self.latency_s}",
        )
        yamlfile.at_most(self.horizontal_m, MAX_GPS_ERROR_M, "gps.horizontal_m", "m")
        yamlfile.at_most(self.vertical_m, MAX_GPS_ERROR_M, "gps.vertical_m", "m")
        yamlfile.at_most(self.tau_s, MAX_TAU_S, "gps.tau_s", "s")


@dataclass(frozen=True)
class EstimatorNoise:
    """The EKF's errors besides the GNSS's: first-order Gauss–Markov, 1-sigma per axis.

    Defaults: the ``realistic`` profile (see :data:`REALISM`).

    Attributes:
        attitude_deg, attitude_tau_s: roll and pitch error, degrees; its correlation time, s.
        heading_deg, heading_tau_s: compass heading bias, degrees; its correlation time, s.
        velocity_m_s, velocity_tau_s: velocity error per axis, m/s; its correlation time, s.
        baro_m, baro_tau_s: drift of the barometric height the EKF flies on, m; its
            correlation time, s.
    """

    attitude_deg: float = 0.3
    attitude_tau_s: float = 30.0
    heading_deg: float = 2.0
    heading_tau_s: float = 600.0
    velocity_m_s: float = 0.05
    velocity_tau_s: float = 5.0
    baro_m: float = 0.25
    baro_tau_s: float = 300.0

    def __post_init__(self) -> None:
        for name, top in (
            ("attitude_deg", MAX_ATTITUDE_ERROR_DEG),
            ("heading_deg", MAX_HEADING_ERROR_DEG),
            ("velocity_m_s", MAX_VELOCITY_ERROR_M_S),
            ("baro_m", MAX_GPS_ERROR_M),
        ):
            value = getattr(self, name)
            _require(
                math.isfinite(value) and value >= 0,
                f"estimator.{name}",
                f"must be >= 0, got {value}",
            )
            yamlfile.at_most(value, top, f"estimator.{name}", "")
        for name in ("attitude_tau_s", "heading_tau_s", "velocity_tau_s", "baro_tau_s"):
            value = getattr(self, name)
            _require(
                math.isfinite(value) and value > 0, f"estimator.{name}", f"must be > 0, got {value}"
            )
            yamlfile.at_most(value, MAX_TAU_S, f"estimator.{name}", "s")


@dataclass(frozen=True)
class Profile:
    """A world's realism: the defaults of its receiver, wind, GNSS and estimator sections."""

    wind: Wind
    gps: GpsNoise
    estimator: EstimatorNoise
    arva: ArvaSettings = ArvaSettings()


REALISM: dict[str, Profile] = {
    # Truth everywhere: the method alone (the paper's setting).
    "ideal": Profile(
        Wind(0.0, 0.0, 0.0),
        GpsNoise(0.0, 0.0, 120.0, 0.0),
        EstimatorNoise(0.0, 30.0, 0.0, 600.0, 0.0, 5.0, 0.0, 300.0),
        # The seed's receiver: 5 % strength noise and the noise floor, nothing else.
        ArvaSettings(
            moment_spread=0.0,
            antenna_noise=0.0,
            gain_error=0.0,
            misalignment_deg=0.0,
            current_noise_a=math.inf,
        ),
    ),
    # A consumer multi-band-less GNSS (u-blox M8/M9 class, SBAS) in a valley, ArduCopter's EKF3
    # after a compass calibration, a light valley breeze. Sources in configs/world.yaml.
    "realistic": Profile(Wind(), GpsNoise(), EstimatorNoise()),
    # A storm front in a narrow couloir: strong gusty wind, poor sky view, a compass upset by
    # the terrain's rock and the vehicle's own currents.
    "harsh": Profile(
        Wind(10.0, 250.0, 3.0, 2.0),
        GpsNoise(2.5, 4.0, 60.0, 0.3),
        EstimatorNoise(1.0, 20.0, 8.0, 300.0, 0.15, 3.0, 0.8, 120.0),
        ArvaSettings(
            moment_spread=0.2,
            antenna_noise=0.06,
            gain_error=0.05,
            misalignment_deg=3.0,
            current_noise_a=15.0,
        ),
    ),
}
DEFAULT_REALISM = "realistic"


@dataclass(frozen=True)
class Transmitter:
    """One buried avalanche transceiver in send mode.

    Attributes:
        channel: its id (1..N), which the receiver reports and ``MAV_CMD_USER_1`` marks.
        pos_ned_m: antenna position, NED metres from home (down positive; ``depth_m`` below
            the terrain surface).
        moment_ned: unit magnetic moment direction in NED (|m| = 1 A·m² nominal).
        depth_m: burial depth below the terrain surface, metres.
        period_s: pulse period, seconds (EN 300 718: 0.9 ± 0.4 s).
        first_pulse_s: simulation time of its first pulse, seconds, in [0, period_s).
    """

    channel: int
    pos_ned_m: tuple[float, float, float]
    moment_ned: tuple[float, float, float]
    depth_m: float
    period_s: float
    first_pulse_s: float

    def __post_init__(self) -> None:
        name = f"transmitter {self.channel}"
        _require(
            isinstance(self.channel, int)
            and not isinstance(self.channel, bool)
            and self.channel >= 1,
            f"{name}.channel",
            f"must be an integer >= 1, got {self.channel!r}",
        )
        _require(
            len(self.pos_ned_m) == 3 and all(math.isfinite(v) for v in self.pos_ned_m),
            f"{name}.pos_ned_m",
            f"expected 3 finite numbers, got {self.pos_ned_m!r}",
        )
        norm = math.sqrt(sum(v * v for v in self.moment_ned)) if len(self.moment_ned) == 3 else 0
        _require(
            abs(norm - 1.0) <= _UNIT_TOLERANCE,
            f"{name}.moment_ned",
            f"expected a unit vector, got {self.moment_ned!r}",
        )
        _require(
            math.isfinite(self.depth_m) and self.depth_m >= 0,
            f"{name}.depth_m",
            f"must be >= 0, got {self.depth_m}",
        )
        _require(
            math.isfinite(self.period_s) and self.period_s > 0,
            f"{name}.period_s",
            f"must be > 0, got {self.period_s}",
        )
        _require(
            math.isfinite(self.first_pulse_s) and 0 <= self.first_pulse_s < self.period_s,
            f"{name}.first_pulse_s",
            f"must be in [0, period_s = {self.period_s}), got {self.first_pulse_s}",
        )


@dataclass(frozen=True)
class ExplicitTransmitter:
    """A transmitter listed in ``world.yaml`` (``transmitters.explicit``), not yet built.

    Attributes:
        ne_m: north, east metres from home; inside the area.
        depth_m: burial depth below the terrain surface, metres.
        moment_ned: unit magnetic moment direction in NED (normalised on parsing).
        period_s: pulse period, seconds; ``None``: drawn from the run's seed.
    """

    ne_m: tuple[float, float]
    depth_m: float
    moment_ned: tuple[float, float, float]
    period_s: float | None = None


@dataclass(frozen=True)
class WorldConfig:
    """What ``world.yaml`` says; the transmitters are not placed yet (see :func:`build_world`).

    Attributes:
        home: the vehicle's start point and the origin of the local NED frame.
        area: the search area (avalanche debris), local north/east metres.
        terrain: the terrain plane through the corner altitudes.
        transmitter_count: how many transmitters the world has: placed at random, or
            ``len(explicit)`` when the file lists them (a ``count`` beside the list is ignored).
        depth_range_m: (min, max) burial depth of the random ones, metres.
        explicit: transmitters listed one by one; when non-empty they replace the random ones.
        arva, wind, gps, estimator: the receiver, weather, GNSS and EKF models.
        realism: the profile whose values the sections left out take (:data:`REALISM`).
    """

    home: Geodetic
    area: Parallelogram
    terrain: TerrainPlane
    transmitter_count: int
    depth_range_m: tuple[float, float]
    explicit: tuple[ExplicitTransmitter, ...] = ()
    arva: ArvaSettings = field(default_factory=ArvaSettings)
    wind: Wind = field(default_factory=Wind)
    gps: GpsNoise = field(default_factory=GpsNoise)
    estimator: EstimatorNoise = field(default_factory=EstimatorNoise)
    realism: str = DEFAULT_REALISM


@dataclass(frozen=True)
class World:
    """One run's ground truth.

    Invariants (checked on construction): the channels are unique, every transmitter lies
    inside the area, ``depth_m`` below the terrain plane.
    """

    home: Geodetic
    area: Parallelogram
    terrain: TerrainPlane
    transmitters: tuple[Transmitter, ...]
    arva: ArvaSettings = field(default_factory=ArvaSettings)
    wind: Wind = field(default_factory=Wind)
    gps: GpsNoise = field(default_factory=GpsNoise)
    estimator: EstimatorNoise = field(default_factory=EstimatorNoise)
    realism: str = DEFAULT_REALISM

    def __post_init__(self) -> None:
        channels = [t.channel for t in self.transmitters]
        _require(
            len(set(channels)) == len(channels),
            "transmitters",
            f"channels must be unique, got {channels}",
        )
        for i, t in enumerate(self.transmitters):
            n, e, d = t.pos_ned_m
            _require(
                self.area.contains(n, e),
                f"transmitters[{i}].pos_ned_m",
                f"({n:.2f}, {e:.2f}) m is outside the area",
            )
            expected = self.ground_down_m(n, e) + t.depth_m
            _require(
                abs(d - expected) <= _DOWN_TOLERANCE_M,
                f"transmitters[{i}].pos_ned_m",
                f"down {d:.3f} m is not depth_m = {t.depth_m} m below the terrain "
                f"(expected {expected:.3f} m)",
            )

    def ground_down_m(self, north_m: float, east_m: float) -> float:
        """The terrain's NED down coordinate under a local point, metres (home at 0 if on it)."""
        return self.terrain.down_m(north_m, east_m, self.home.alt_m)


# ---------------------------------------------------------------------------------------------
# Parsing: raw YAML -> WorldConfig. Every error is a ConfigError naming the dotted field.


def default_world_path() -> pathlib.Path:
    """``<repo>/configs/world.yaml``, found from this file's location."""
    return pathlib.Path(__file__).resolve().parent.parent / "configs" / "world.yaml"


def load_world_config(path: pathlib.Path | None = None) -> WorldConfig:
    """Read and validate a world file (``None``: :func:`default_world_path`)."""
    path = default_world_path() if path is None else pathlib.Path(path)
    data = yamlfile.load_yaml(path)
    return parse_world_config(data, source=str(path))


def _parse_home(value: object) -> Geodetic:
    home = yamlfile.mapping(
        value, "home", ("lat_deg", "lon_deg", "alt_m"), ("lat_deg", "lon_deg", "alt_m")
    )
    lat = yamlfile.number(home["lat_deg"], "home.lat_deg")
    lon = yamlfile.number(home["lon_deg"], "home.lon_deg")
    alt = yamlfile.number(home["alt_m"], "home.alt_m")
    if not -90.0 <= lat <= 90.0:
        raise ConfigError("home.lat_deg", f"must be in [-90, 90] degrees, got {lat}")
    if not -180.0 <= lon <= 180.0:
        raise ConfigError("home.lon_deg", f"must be in [-180, 180] degrees, got {lon}")
    return Geodetic(lat, lon, alt)


def _parse_area(value: object, home: Geodetic) -> tuple[Parallelogram, TerrainPlane]:
    parallelogram, terrain = parse_area(value).resolve(home)
    plane_at_home = terrain.alt_m(0.0, 0.0)
    off = home.alt_m - plane_at_home
    if abs(off) > HOME_ON_PLANE_TOLERANCE_M:
        raise ConfigError(
            "home.alt_m",
            f"{home.alt_m} m is {abs(off):.2f} m {'below' if off < 0 else 'above'} the terrain "
            f"plane, which gives {plane_at_home:.2f} m at home (n = e = 0): the vehicle starts "
            "on the ground",
        )
    return parallelogram, terrain


def _parse_depth_range(value: object, name: str) -> tuple[float, float]:
    lo, hi = yamlfile.numbers(value, name, "[min, max] in metres", 2)
    if lo < 0:
        raise ConfigError(name, f"depths must be >= 0, got {lo}")
    if lo > hi:
        raise ConfigError(name, f"min {lo} m is above max {hi} m")
    yamlfile.at_most(hi, MAX_BURIAL_M, name, "m")
    return lo, hi


def _parse_explicit(value: object, area: Parallelogram) -> tuple[ExplicitTransmitter, ...]:
    name = "transmitters.explicit"
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ConfigError(name, f"expected a list of transmitters, got {value!r}")
    if not value:
        raise ConfigError(name, "empty: list at least one transmitter, or omit it and use count")
    if len(value) > MAX_TRANSMITTERS:
        raise ConfigError(name, f"at most {MAX_TRANSMITTERS} transmitters, got {len(value)}")
    out = []
    for i, item in enumerate(value):
        here = f"{name}[{i}]"
        tx = yamlfile.mapping(
            item,
            here,
            ("ne_m", "depth_m", "moment_ned", "period_s"),
            ("ne_m", "depth_m", "moment_ned"),
        )
        n, e = yamlfile.numbers(tx["ne_m"], f"{here}.ne_m", "[north, east] in metres", 2)
        if not area.contains(n, e):
            off = area.distance_outside_m(n, e)
            raise ConfigError(f"{here}.ne_m", f"({n}, {e}) m is outside the area (by {off:.2f} m)")
        depth = yamlfile.number(tx["depth_m"], f"{here}.depth_m", minimum=0.0)
        mx, my, mz = yamlfile.numbers(
            tx["moment_ned"], f"{here}.moment_ned", "[n, e, d] direction", 3
        )
        norm = math.sqrt(mx * mx + my * my + mz * mz)
        if norm < 1e-9:
            raise ConfigError(f"{here}.moment_ned", "the moment direction is zero")
        period = None
        if "period_s" in tx:
            period = yamlfile.number(tx["period_s"], f"{here}.period_s")
            if not PERIOD_MIN_S <= period <= PERIOD_MAX_S:
                raise ConfigError(
                    f"{here}.period_s",
                    f"must be in [{PERIOD_MIN_S:.1f}, {PERIOD_MAX_S:.1f}] s (EN 300 718: "
                    f"0.9 ± 0.4 s), got {period}",
                )
        out.append(ExplicitTransmitter((n, e), depth, (mx / norm, my / norm, mz / norm), period))
    return tuple(out)


_Settings = TypeVar("_Settings", ArvaSettings, Wind, GpsNoise, EstimatorNoise)


def _parse_settings(
    value: object, name: str, base: _Settings, infinite: Sequence[str] = ()
) -> _Settings:
    """A section's values over ``base`` (the profile's): every key left out keeps base's."""
    keys = tuple(f.name for f in dataclasses.fields(base))
    # A section whose keys are all commented out reads as null: the defaults.
    section = yamlfile.mapping({} if value is None else value, name, keys)
    kwargs = {
        key: yamlfile.number(section[key], f"{name}.{key}", allow_inf=key in infinite)
        for key in keys
        if key in section
    }
    return dataclasses.replace(base, **kwargs)


def _parse_realism(value: object) -> str:
    if value is None:
        return DEFAULT_REALISM
    if not isinstance(value, str) or value not in REALISM:
        raise ConfigError("realism", f"expected one of {', '.join(REALISM)}, got {value!r}")
    return value


def parse_world_config(data: object, source: str = "world.yaml") -> WorldConfig:
    """Validate an already-loaded YAML document (see ``configs/world.yaml``) into a config.

    Raises:
        ConfigError: naming the dotted field (``area.corners_ne_m[2]``) and the reason.
    """
    if data is None:
        raise ConfigError(source, "empty: expected the sections home, area, transmitters")
    sections = ("realism", "home", "area", "transmitters", "arva", "wind", "gps", "estimator")
    if not isinstance(data, Mapping):
        raise ConfigError(source, f"expected a mapping of {', '.join(sections)}, got {data!r}")
    top = yamlfile.mapping(data, "", sections, ("home", "area", "transmitters"))
    home = _parse_home(top["home"])
    area, terrain = _parse_area(top["area"], home)

    tx = yamlfile.mapping(top["transmitters"], "transmitters", ("count", "depth_m", "explicit"))
    explicit = _parse_explicit(tx["explicit"], area) if "explicit" in tx else ()
    count = 0
    if "count" in tx:
        raw = tx["count"]
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError("transmitters.count", f"expected a whole number, got {raw!r}")
        count = raw
        if not 0 <= count <= MAX_TRANSMITTERS:
            raise ConfigError(
                "transmitters.count", f"must be in [0, {MAX_TRANSMITTERS}], got {count}"
            )
    elif not explicit:
        raise ConfigError("transmitters.count", "missing (or list them under explicit)")
    if explicit:
        count = len(explicit)  # the list replaces count: the world has exactly these
    depth_range = (
        _parse_depth_range(tx["depth_m"], "transmitters.depth_m") if "depth_m" in tx else (0.5, 2.0)
    )

    realism = _parse_realism(top.get("realism"))
    profile = REALISM[realism]
    arva = _parse_settings(top.get("arva"), "arva", profile.arva, ARVA_INFINITE)
    wind = _parse_settings(top.get("wind"), "wind", profile.wind)
    gps = _parse_settings(top.get("gps"), "gps", profile.gps)
    estimator = _parse_settings(top.get("estimator"), "estimator", profile.estimator)
    return WorldConfig(
        home, area, terrain, count, depth_range, explicit, arva, wind, gps, estimator, realism
    )


# ---------------------------------------------------------------------------------------------
# One run's world, drawn from the run's generator.


def _random_unit_vector(rng: np.random.Generator) -> Vec3:
    """Uniform on the unit sphere: a normalised isotropic Gaussian."""
    while True:
        x, y, z = rng.standard_normal(3).tolist()
        norm = math.sqrt(x * x + y * y + z * z)
        if norm > 1e-9:
            return x / norm, y / norm, z / norm


def _random_period(rng: np.random.Generator) -> float:
    return float(rng.uniform(PERIOD_MIN_S, PERIOD_MAX_S))


def build_world(config: WorldConfig, rng: np.random.Generator) -> World:
    """Draw one run's ground truth.

    Random transmitters (``transmitter_count`` of them unless ``explicit`` lists some) are
    uniform over the area's surface, with a moment uniform on the sphere and a depth uniform
    in ``depth_range_m``. Each transmitter's pulse period is uniform in 0.9 ± 0.4 s unless
    given, its first pulse uniform in [0, period). Channels are 1..N in order.
    """
    home, area, terrain = config.home, config.area, config.terrain

    def placed(
        channel: int, ne: tuple[float, float], depth: float, moment: Vec3, period: float
    ) -> Transmitter:
        n, e = ne
        down = terrain.down_m(n, e, home.alt_m) + depth
        # uniform(0, p) can round up to p itself; keep the first pulse strictly inside [0, p).
        first = float(rng.uniform(0.0, period)) % period
        return Transmitter(channel, (n, e, down), moment, depth, period, first)

    transmitters = []
    if config.explicit:
        for i, ex in enumerate(config.explicit):
            period = ex.period_s if ex.period_s is not None else _random_period(rng)
            transmitters.append(placed(i + 1, ex.ne_m, ex.depth_m, ex.moment_ned, period))
    else:
        a, b, _, d = area.corners_ne_m
        lo, hi = config.depth_range_m
        for i in range(config.transmitter_count):
            u, v = rng.random(2).tolist()
            # A + u·AB + v·AD: an affine map of the unit square, so uniform over the area.
            n = a[0] + u * (b[0] - a[0]) + v * (d[0] - a[0])
            e = a[1] + u * (b[1] - a[1]) + v * (d[1] - a[1])
            moment = _random_unit_vector(rng)
            depth = float(rng.uniform(lo, hi))
            transmitters.append(placed(i + 1, (n, e), depth, moment, _random_period(rng)))
    return World(
        home,
        area,
        terrain,
        tuple(transmitters),
        config.arva,
        config.wind,
        config.gps,
        config.estimator,
        config.realism,
    )


# ---------------------------------------------------------------------------------------------
# The truth file, for the evaluation step after landing.


def truth_dict(world: World) -> dict[str, Any]:
    """The run's ground truth as JSON-ready data (NED metres from home, degrees, AMSL metres)."""
    home = world.home

    def latlon(n: float, e: float, d: float) -> dict[str, float]:
        g = geodetic_from_ned(home, n, e, d)
        return {"lat_deg": g.lat_deg, "lon_deg": g.lon_deg, "alt_m": g.alt_m}

    corners = world.area.corners_ne_m
    return {
        "realism": world.realism,
        "home": {"lat_deg": home.lat_deg, "lon_deg": home.lon_deg, "alt_m": home.alt_m},
        "area": {
            "corners_ne_m": [[n, e] for n, e in corners],
            "corners_latlon_deg": [
                [g["lat_deg"], g["lon_deg"]] for g in (latlon(n, e, 0.0) for n, e in corners)
            ],
            "corner_alt_m": [world.terrain.alt_m(n, e) for n, e in corners],
        },
        "terrain": {
            "alt0_m": world.terrain.alt0_m,
            "grad_n": world.terrain.grad_n,
            "grad_e": world.terrain.grad_e,
            "slope_deg": world.terrain.slope_deg,
        },
        "transmitters": [
            {
                "channel": t.channel,
                "pos_ned_m": list(t.pos_ned_m),
                **latlon(*t.pos_ned_m),
                "moment_ned": list(t.moment_ned),
                "depth_m": t.depth_m,
                "period_s": t.period_s,
                "first_pulse_s": t.first_pulse_s,
            }
            for t in world.transmitters
        ],
    }


def write_truth(world: World, path: pathlib.Path) -> None:
    """Write :func:`truth_dict` as JSON, atomically: readers see the old file or the new one."""
    path = pathlib.Path(path)
    text = json.dumps(truth_dict(world), indent=2, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
