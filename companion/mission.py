"""The search mission as an explicit state machine, one step per control tick.

    CONNECT → WAIT_HEALTHY (GPS fix, home, the ARVA receiver heard) → SET_GUIDED → ARM
      → TAKEOFF → TRANSIT → SEARCH
    TRANSIT / SEARCH / REJOIN ──(a signal ≤ 35 m, or a tracked one being passed by)──▶ APPROACH
    APPROACH: flux following (eq. 8-10); flown by the dipole fit where the flux cannot lead
      ──(≤ 2.5 m, or closest at the terrain offset)──▶ FINE_SEARCH → MARK → REJOIN → SEARCH
    all expected found → RETURN → LAND → DONE
    pattern flown (it ends at home) → coverage of the reported track → HOLES (a pass through
      each hole, battery allowing) → RETURN → LAND → DONE: AREA_COVERED if no hole is left,
      else INCOMPLETE
    in flight, a departure the Supervisor names (disarmed, landed, mode changed, off the
      setpoints, too low, the receiver silent or on a foreign clock) → its safe action
      (RTL, or LAND on the ground) → ABORTED, waiting for the vehicle to disarm → DONE;
      interrupt() (SIGINT, SIGTERM) the same with outcome INTERRUPTED

Every motion is a Ruckig motion from the last commanded state (``SetpointGenerator``), so no
transition jumps. The mission knows only the search configuration and what arrives over
MAVLink; it reads no ground truth and imports nothing of the simulator. Time is the vehicle's.
"""

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import AvalancheError, Geodetic, Parallelogram, TerrainPlane, geodetic_from_ned
from companion.background import Background
from companion.config import SearchConfig
from companion.coverage import Pattern, plan_pattern
from companion.errors import CompanionError
from companion.flown import LISTEN_S, Coverage, flown_coverage
from companion.localise import VictimEstimate, fit_dipole, full_field_distance, locate
from companion.outcome import Fault, Outcome
from companion.resume import MissionState, SavedVictim
from companion.supervise import Departure, Supervisor
from companion.trajectory import PathTrajectory, SetpointGenerator, State, plan_trajectory
from companion.vehicle import GUIDED, LAND, RTL, ArvaReading, VehicleLink

__all__ = ["Fault", "Mission", "Outcome", "Phase"]

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]

HEALTHY_TIMEOUT_S = 60.0
ARM_TIMEOUT_S = 30.0
TAKEOFF_TOLERANCE_M = 0.5
TAKEOFF_TIMEOUT_S = 60.0
STALL_READINGS = 4
"""At the terrain offset, this many readings without getting closer end the approach."""
STALL_PROGRESS_M = 0.15
STALL_MAX_DISTANCE_M = 8.0
MAX_APPROACH_S = 180.0
MAX_FINE_SEARCH_S = 90.0
WAYPOINT_REACHED_M = 0.25
FLOOR_GAIN_PER_S = 1.0
PROGRESS_PERIOD_S = 5.0
"""How often the coverage shown on the progress bar is measured, vehicle seconds."""
TAKEOVER_HEIGHT_M = 1.0
"""Armed and this high above home (or IN_AIR): a vehicle already flying, to take over."""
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
RETRY_AFTER_S = 20.0
"""An abandoned approach is tried again, at the earliest this long after."""
ABORT_WAIT_S = 600.0
"""After a fault, how long the mission waits for the vehicle to disarm (an RTL from afar)."""
HOLES_MIN_BATTERY_PCT = 30
"""Holes are flown only with at least this much battery left (or none reported)."""
HOLE_PASS_EXTENSION_M = 10.0
"""A pass through a hole starts and ends this far beyond it."""
BY_FIT_MAX_UNCERTAINTY_M = 3.0
"""A dipole fit this good (1-σ) may lead the approach where the flux cannot."""
BY_FIT_SILENCE_S = 30.0
"""How long, beyond the signal hold, the approach may fly by the fit without a reading."""
FINE_RANGE_M = 5.0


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


_GROUND_PHASES = (Phase.CONNECT, Phase.WAIT_HEALTHY, Phase.SET_GUIDED, Phase.ARM)
_FLYING_PHASES = (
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
class FoundVictim:
    """A located transmitter."""

    id: int
    channel: int
    estimate: VictimEstimate
    baseline: VictimEstimate
    time_found_s: float
    geodetic: Geodetic
    marked: bool = False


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
    flux: list[tuple[float, float, float, float, float, int]] = field(default_factory=list)
    """(n, e, flux_n, flux_e, distance, channel) where a signal was tracked."""
    readings: dict[int, list[ArvaReading]] = field(default_factory=dict)


class Mission:
    """The companion's mission logic, driven by ``tick(now_s)`` at the control rate."""

    def __init__(
        self,
        config: SearchConfig,
        link: VehicleLink,
        *,
        deterministic: bool = True,
        resume: MissionState | None = None,
        on_change: Callable[[MissionState], None] | None = None,
    ) -> None:
        """``deterministic``: results of background work are taken up at fixed ticks (lockstep
        runs, tests); otherwise as soon as they are ready, never waiting (paced, real).
        ``resume``: a saved state to continue (``fly --resume``); ``on_change``: told the
        state after every change (to save it)."""
        self.config = config
        self.resume = resume
        self.on_change = on_change
        self.start_ne_m: tuple[float, float] | None = None
        self.pattern_done = False
        self.taking_over = False
        self.link = link
        self.background = Background(deterministic)
        self.now_s = 0.0
        self.period_s = config.setpoint_period_s
        self.phase = Phase.CONNECT
        self.phase_since_s = 0.0
        self.outcome: Outcome | None = None
        self.fault: Fault | None = None
        self.error: str | None = None
        self.victims: list[FoundVictim] = []
        self.found_channels: set[int] = set()
        self.record = MissionRecord()
        self.site: Site | None = None
        self._ground_plan: tuple[Pattern, PathTrajectory] | None = None
        self.plan: Plan | None = None
        self.yaw_rad = 0.0
        self.leave_tau_s = 0.0
        self.approach: Approach | None = None
        self.mission_start_s: float | None = None
        self.mission_end_s: float | None = None
        self.last_heartbeat_s = -math.inf
        self.attempts = 0
        self.contacts: dict[int, Contact] = {}
        self.supervisor = Supervisor()
        self.last_sent: State | None = None
        self._sent_s = -math.inf
        self.coverage: Coverage | None = None
        self._coverage_so_far = 0.0
        self._progress_s = -math.inf
        self.hole_passes: list[tuple[float, float]] | None = None
        """The points still to fly through the holes (None: the holes are not being flown)."""

    # --- helpers -----------------------------------------------------------------------

    def _need_site(self) -> Site:
        if self.site is None:
            raise CompanionError(f"{self.phase.value}: the vehicle's home is not known yet")
        return self.site

    def _need_plan(self) -> Plan:
        if self.plan is None:
            raise CompanionError(f"{self.phase.value}: no search pattern planned yet")
        return self.plan

    def _need_approach(self) -> Approach:
        if self.approach is None:
            raise CompanionError(f"{self.phase.value}: no approach under way")
        return self.approach

    def _position(self) -> Vec3:
        pos = self.link.telemetry.pos_ned_m
        if pos is None:
            raise CompanionError(f"{self.phase.value}: no position from the vehicle yet")
        return pos

    @property
    def done(self) -> bool:
        """Nothing more to do: landed and disarmed, or the link is gone."""
        return self.phase is Phase.DONE or (
            self.phase is Phase.ABORTED and self.outcome is Outcome.ABORTED_LINK
        )

    @property
    def coverage_progress(self) -> float:
        """The report's coverage of the track flown so far (for the progress display),
        measured every :data:`PROGRESS_PERIOD_S` in the background."""
        if self.coverage is not None:
            return self.coverage.fraction
        return self._coverage_so_far

    def _goto(self, phase: Phase, now_s: float, why: str = "") -> None:
        log.info("%7.2f s  %s → %s  %s", now_s, self.phase.value, phase.value, why)
        self.record.transitions.append((now_s, self.phase.value, phase.value, why))
        self.phase = phase
        self.phase_since_s = now_s
        self.attempts = 0
        if self.done:
            self._announce_end()
        self._changed()

    def state(self) -> MissionState:
        """What another companion needs to take over this search (see companion.resume)."""
        return MissionState(
            phase=self.phase.value,
            start_ne_m=self.start_ne_m,
            leave_tau_s=self.leave_tau_s,
            pattern_done=self.pattern_done,
            mission_start_s=self.mission_start_s,
            victims=tuple(
                SavedVictim(
                    v.id, v.channel, v.estimate, v.baseline, v.time_found_s, v.geodetic, v.marked
                )
                for v in self.victims
            ),
        )

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change(self.state())

    def _announce_end(self) -> None:
        """Tell the ground (and the log: a report can be rebuilt from it) how it ended."""
        outcome = (self.outcome or Outcome.ERROR).value
        self.link.statustext(
            f"MISSION {outcome} {len(self.victims)}/{self.config.expected_victims}",
            mavlink.MAV_SEVERITY_NOTICE,
        )

    def fail(
        self, outcome: Outcome, now_s: float, why: str, fault: Fault, action: int | None = None
    ) -> None:
        """End the mission: name the fault, command the safe action, wait for the vehicle.

        ``action``: the mode to command (RTL, LAND), if the vehicle is armed and there is a
        link to command it over; None leaves the vehicle to what it is doing.
        """
        if self.phase in (Phase.ABORTED, Phase.DONE):
            return
        self.error = why
        self.outcome = outcome
        self.fault = fault
        log.warning("%s: %s", fault.value, why)
        self.link.statustext(f"{fault.value}: {why}"[:50], mavlink.MAV_SEVERITY_CRITICAL)
        if action is not None and self.link.telemetry.armed:
            self.link.set_mode(action)
        self.mission_end_s = now_s  # until the vehicle is seen to disarm
        self._goto(Phase.ABORTED, now_s, why)

    def end_now(self, outcome: Outcome, now_s: float, why: str, fault: Fault) -> None:
        """End the mission at once: the link or the vehicle is gone, nothing to wait for."""
        if self.phase is Phase.DONE:
            return
        if self.outcome is None or self.phase is not Phase.ABORTED:
            self.error, self.outcome, self.fault = why, outcome, fault
        self.mission_end_s = self.mission_end_s or now_s
        self._goto(Phase.DONE, now_s, why)

    def interrupt(self, now_s: float, why: str = "stopped by the user") -> None:
        """The user stopped the mission: the vehicle returns (RTL) and the mission waits."""
        if self.phase in (Phase.ABORTED, Phase.DONE):
            return
        tm = self.link.telemetry
        airborne = tm.armed and self.phase not in (Phase.CONNECT, Phase.WAIT_HEALTHY)
        if tm.armed and self.phase is Phase.LAND:
            action: int | None = None  # already landing: let it
        elif airborne and self.phase not in (Phase.SET_GUIDED, Phase.ARM):
            action = RTL
        elif tm.armed:
            action = None
            self.link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        else:
            action = None
        self.fail(Outcome.INTERRUPTED, now_s, why, Fault.USER_STOP, action)

    def _depart(self, now_s: float, d: Departure) -> None:
        self.approach = None
        self.fail(Outcome.ABORTED_FAILSAFE, now_s, d.why, d.fault, d.action)

    def _terrain_down(self, n: float, e: float) -> float:
        site = self._need_site()
        return site.terrain.down_m(n, e, site.origin.alt_m)

    def _floor_down(self, n: float, e: float) -> float:
        """The lowest the vehicle may go (eq. 9–10): terrain plane + offset_to_plane."""
        return self._terrain_down(n, e) - self.config.approach.offset_to_plane_m

    def _max_descent(self, n: float, e: float, d: float, vn: float, ve: float) -> float:
        """The fastest descent (down velocity, m/s) that stays above the floor (eq. 9–10).

        Closes the gap to the floor at FLOOR_GAIN_PER_S and feeds forward how fast the floor
        rises under the horizontal velocity (vn, ve) m/s: without it, flying uphill on a slope
        sinks below the floor by slope · speed / gain.
        """
        floor = self._floor_down(n, e)
        return FLOOR_GAIN_PER_S * (floor - d) + (self._floor_down(n + vn, e + ve) - floor)

    def _heard(self, r: ArvaReading) -> None:
        """Record a reading; keep track of every transmitter heard and not yet found."""
        self.record.readings.setdefault(r.channel, []).append(r)
        flux = self.record.flux
        spaced = not flux or math.dist(flux[-1][:2], r.pos_ned_m[:2]) >= FLUX_ARROW_SPACING_M
        if r.distance_m <= self.config.sensor.track_range_m and spaced:
            flux.append(
                (
                    r.pos_ned_m[0],
                    r.pos_ned_m[1],
                    r.flux_ned[0],
                    r.flux_ned[1],
                    r.distance_m,
                    r.channel,
                )
            )
        if r.channel in self.found_channels:
            return
        d = full_field_distance(r)
        c = self.contacts.get(r.channel)
        if c is None:
            self.contacts[r.channel] = Contact(r.channel, r, d, d)
        else:
            c.last = r
            c.last_m = d
            c.closest_m = min(c.closest_m, d)

    def _send(self, s: State) -> None:
        """Stream one setpoint; near the terrain offset, none that carries it into the snow.

        Within :data:`NEAR_FLOOR_M` above the floor, the downward velocity and acceleration
        sent taper to zero at the floor (the position target still descends): should the
        stream stall, the autopilot flies on along a feed-forward that ends at the floor, not
        into the snow. The taper is continuous, so the stream still never jumps.
        """
        self.last_sent = s
        self._sent_s = self.now_s
        vel, acc = s.vel_ned_m_s, s.acc_ned_m_s2
        n, e, d = s.pos_ned_m
        if self.site is not None and (vel[2] > 0.0 or acc[2] > 0.0):
            taper = min(max((self._floor_down(n, e) - d) / NEAR_FLOOR_M, 0.0), 1.0)
            vel = (vel[0], vel[1], vel[2] * taper if vel[2] > 0.0 else vel[2])
            acc = (acc[0], acc[1], acc[2] * taper if acc[2] > 0.0 else acc[2])
        self.link.setpoint(s.pos_ned_m, vel, acc, self.yaw_rad)

    # --- the tick -------------------------------------------------------------------------

    def tick(self, now_s: float) -> None:
        """One control period at vehicle time ``now_s``."""
        self.now_s = now_s
        link = self.link
        tm = link.telemetry
        if now_s - self.last_heartbeat_s >= 1.0:
            link.heartbeat()
            self.last_heartbeat_s = now_s
        link.retry_commands()
        new_readings = [r for r in link.readings if self.supervisor.admit(r, now_s)]
        link.readings.clear()
        for r in new_readings:
            if r.has_signal:
                self._heard(r)
        if tm.pos_ned_m is not None and tm.armed and self.phase not in _GROUND_PHASES:
            self.record.track.append((now_s, *tm.pos_ned_m))
            last = self.supervisor.last_reading_s
            self.record.listening.append(last is not None and now_s - last <= LISTEN_S)
        self._progress(now_s)
        if self.phase in _FLYING_PHASES or self.phase is Phase.TAKEOFF:
            departure = self._supervise(now_s)
            if departure is not None:
                self._depart(now_s, departure)
                return
        self._handle(now_s, new_readings)
        if self.phase in _FLYING_PHASES and self._sent_s != now_s:
            # A phase that ended without a setpoint hands the tick to the next one: in flight,
            # no control period goes without its setpoint.
            self._handle(now_s, [])

    def _handle(self, now_s: float, readings: list[ArvaReading]) -> None:
        getattr(self, f"_tick_{self.phase.name.lower()}")(now_s, readings)

    def _progress(self, now_s: float) -> None:
        """Keep the displayed coverage the report's: measured in the background now and then."""
        ready, cov = self.background.take("progress", now_s)
        if ready:
            self._coverage_so_far = cov.fraction
        if self.phase in _FLYING_PHASES and now_s - self._progress_s >= PROGRESS_PERIOD_S:
            self._progress_s = now_s
            self._submit_coverage("progress", now_s)

    def _submit_coverage(self, job: str, now_s: float) -> None:
        site, model = self._need_site(), self.config.detection
        track = np.asarray(self.record.track, dtype=float).reshape(-1, 4)
        listening = np.asarray(self.record.listening, dtype=bool)
        self.background.submit(
            job,
            now_s,
            lambda: flown_coverage(
                site.area, site.terrain, site.origin.alt_m, track, listening, model
            ),
        )

    def _supervise(self, now_s: float) -> Departure | None:
        tm = self.link.telemetry
        if self.phase is Phase.TAKEOFF:
            # On its way up: armed and in GUIDED; the ground and the setpoints come later.
            if tm.armed and tm.custom_mode == GUIDED:
                return None
            return self.supervisor.check(now_s, tm, GUIDED, None, None)
        pos = tm.pos_ned_m
        ground = self._terrain_down(pos[0], pos[1]) if pos is not None else None
        return self.supervisor.check(now_s, tm, GUIDED, self.last_sent, ground)

    # --- start-up --------------------------------------------------------------------------

    def _tick_connect(self, now_s: float, readings: list[ArvaReading]) -> None:
        link = self.link
        if not link.telemetry.heartbeat_seen:
            return
        rate = self.config.control_rate_hz
        for msg_id, hz in (
            (mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0),
            (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
            (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0),
            (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
            (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0),
            (mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5),
            (mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 5.0),
        ):
            link.request_interval(msg_id, hz)
        link.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        link.request_parameters()
        self._goto(Phase.WAIT_HEALTHY, now_s, "heartbeat")

    def _tick_wait_healthy(self, now_s: float, readings: list[ArvaReading]) -> None:
        tm = self.link.telemetry
        origin = tm.origin
        if tm.position_ok and origin is not None and tm.receiver_seen:
            area, terrain = self.config.area.resolve(origin)
            self.site = Site(origin, area, terrain)
            # The whole plan, made and checked on the ground: nothing to compute in the air. A
            # resumed search plans the same pattern from the same point as before.
            n, e, _ = self._position()
            saved = self.resume.start_ne_m if self.resume is not None else None
            self.start_ne_m = saved or (n, e)
            try:
                pattern = plan_pattern(area, terrain, origin.alt_m, self.start_ne_m, self.config)
            except AvalancheError as exc:
                self._error(now_s, f"not taking off: {exc}")
                return
            trajectory = plan_trajectory(pattern, self.config.limits)
            log.info(
                "pattern: %d lines %.0f m apart, %.0f m, %.0f s (timed in %.1f ms)",
                pattern.n_lines,
                pattern.line_spacing_m,
                pattern.length_m,
                trajectory.duration_s,
                trajectory.planning_time_s * 1e3,
            )
            self._ground_plan = (pattern, trajectory)
            if self._airborne():
                # A vehicle already flying (a companion restarted mid-search): take it over,
                # never take off again or land it in the debris.
                self.taking_over = True
                if tm.custom_mode == GUIDED:
                    self._take_over(now_s)
                    return
            self._goto(Phase.SET_GUIDED, now_s, "GPS fix, home known, receiver present")
            self.link.set_mode(GUIDED)
        elif now_s - self.phase_since_s > HEALTHY_TIMEOUT_S:
            # A search without a working transceiver would only pretend to search.
            missing = [
                what
                for what, ok in (
                    ("GPS fix", tm.gps_fix >= 3),
                    ("home position", origin is not None),
                    ("ARVA receiver (component 158) heard", tm.receiver_seen),
                )
                if not ok
            ]
            self._error(now_s, f"not taking off: no {', no '.join(missing)}")
        elif now_s - self.phase_since_s > 2.0 * (self.attempts + 1):
            self.attempts += 1
            self.link.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)

    def _error(self, now_s: float, why: str) -> None:
        self.error = why
        log.error("%s", why)
        self.outcome = Outcome.ERROR
        self.mission_end_s = now_s
        if self.link.telemetry.armed:
            self.link.set_mode(LAND)
            self._goto(Phase.LAND, now_s, why)
        else:
            self._goto(Phase.DONE, now_s, why)

    def _command_step(
        self,
        now_s: float,
        command: int,
        done: bool,
        retry: Callable[[], None],
        timeout_s: float,
        what: str,
    ) -> bool:
        """Shared handling of a command awaited as a state: True once ``done`` holds."""
        if done:
            return True
        result = self.link.command_result(command)
        if result is not None and result != mavlink.MAV_RESULT_ACCEPTED:
            if now_s - self.phase_since_s > timeout_s:
                reason = self._last_statustext() or f"result {result}"
                self._error(now_s, f"{what} refused: {reason}")
                return False
            if now_s - self.link.pending[command].sent_s > 1.0:
                retry()  # refused for now (pre-arm checks settling): try again each second
        return False

    def _last_statustext(self) -> str | None:
        texts = self.link.telemetry.statustexts
        return texts[-1][2] if texts else None

    def _tick_set_guided(self, now_s: float, readings: list[ArvaReading]) -> None:
        tm = self.link.telemetry
        if self._command_step(
            now_s,
            mavlink.MAV_CMD_DO_SET_MODE,
            tm.custom_mode == GUIDED,
            lambda: self.link.set_mode(GUIDED),
            HEALTHY_TIMEOUT_S,
            "GUIDED",
        ):
            if self.taking_over:
                self._take_over(now_s)
                return
            self._goto(Phase.ARM, now_s, "GUIDED")
            self.link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def _tick_arm(self, now_s: float, readings: list[ArvaReading]) -> None:
        tm = self.link.telemetry
        if self._command_step(
            now_s,
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
            tm.armed,
            lambda: self.link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1),
            ARM_TIMEOUT_S,
            "arming",
        ):
            self._goto(Phase.TAKEOFF, now_s, "armed")
            self.supervisor.start_listening(now_s)
            self.mission_start_s = now_s
            self.yaw_rad = tm.yaw_rad
            self.link.command(
                mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, self.config.takeoff_alt_m
            )

    def _tick_takeoff(self, now_s: float, readings: list[ArvaReading]) -> None:
        tm = self.link.telemetry
        if tm.pos_ned_m is None or tm.home_ned_m is None:
            return
        alt = tm.home_ned_m[2] - tm.pos_ned_m[2]
        result = self.link.command_result(mavlink.MAV_CMD_NAV_TAKEOFF)
        if result is not None and result != mavlink.MAV_RESULT_ACCEPTED:
            self._error(now_s, f"take-off refused: {self._last_statustext() or result}")
            return
        if (
            abs(alt - self.config.takeoff_alt_m) <= TAKEOFF_TOLERANCE_M
            and abs(tm.vel_ned_m_s[2]) < 0.3
        ):
            self._plan(now_s)
        elif now_s - self.phase_since_s > TAKEOFF_TIMEOUT_S:
            self._error(now_s, f"take-off did not reach {self.config.takeoff_alt_m} m")

    def _airborne(self) -> bool:
        tm = self.link.telemetry
        if not tm.armed:
            return False
        if tm.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR:
            return True
        pos, home = tm.pos_ned_m, tm.home_ned_m
        return pos is not None and home is not None and home[2] - pos[2] > TAKEOVER_HEIGHT_M

    def _take_over(self, now_s: float) -> None:
        """Continue with a vehicle already in the air: from where it is, as it moves."""
        tm = self.link.telemetry
        self.supervisor.start_listening(now_s)
        self.yaw_rad = tm.yaw_rad
        if self.resume is None:
            # A new search: what an earlier companion marked must be heard again.
            self.link.command(
                mavlink.MAV_CMD_USER_1, 0, 1, component=mavlink.MAV_COMP_ID_PERIPHERAL
            )
        self._plan(now_s, took_over=True)

    def _restore(self, now_s: float) -> None:
        """A resumed search: the victims found before, marked again on the receiver."""
        r = self.resume
        if r is None:
            return
        self.mission_start_s = r.mission_start_s if r.mission_start_s is not None else now_s
        self.victims = [
            FoundVictim(
                v.id, v.channel, v.estimate, v.baseline, v.time_found_s, v.geodetic, v.marked
            )
            for v in r.victims
        ]
        self.found_channels = {v.channel for v in r.victims}
        for v in r.victims:
            # Receivers keep their marks, but one restarted meanwhile would lock on it again.
            self.link.send_command(
                mavlink.MAV_CMD_USER_1, v.channel, component=mavlink.MAV_COMP_ID_PERIPHERAL
            )

    def _plan(self, now_s: float, took_over: bool = False) -> None:
        """Fly the plan made on the ground: a transit from here to its first point; or, for a
        resumed search, back to where the pattern was left."""
        if self._ground_plan is None:
            raise CompanionError("takeoff: no plan made on the ground")
        pattern, trajectory = self._ground_plan
        n, e, d = self._position()
        if self.mission_start_s is None:
            self.mission_start_s = now_s
        self._restore(now_s)
        vel = self.link.telemetry.vel_ned_m_s if took_over else (0.0, 0.0, 0.0)
        start = State((n, e, d), vel, (0.0, 0.0, 0.0))
        gen = SetpointGenerator(
            self.config.limits, self.period_s, start, frame_yaw_rad=trajectory.frame_yaw_rad
        )
        self.plan = Plan(pattern, trajectory, gen)
        r = self.resume
        if r is not None and r.pattern_done:
            self._pattern_flown(now_s)
        elif r is not None:
            self.leave_tau_s = r.leave_tau_s
            self._goto(Phase.REJOIN, now_s, f"resumed: {len(self.victims)} victims found before")
        else:
            why = "took over an airborne vehicle" if took_over else "at take-off altitude"
            self._goto(Phase.TRANSIT, now_s, why)
            self._tick_transit(now_s, [])

    # --- flying -------------------------------------------------------------------------------

    def _tick_transit(self, now_s: float, readings: list[ArvaReading]) -> None:
        if self._watch_for_signal(now_s):
            # Heard on the way in: found first, the pattern then starts from its beginning.
            self._tick_approach(now_s, [])
            return
        plan = self._need_plan()
        self._send(plan.gen.goto(plan.trajectory.state_at(0.0)))
        if plan.gen.finished:
            plan.gen.start_following(plan.trajectory, 0.0)
            self._goto(Phase.SEARCH, now_s, "at the pattern's first point")

    def _fresh_contact(self, now_s: float) -> Contact | None:
        """The nearest transmitter heard within the signal-hold time and not given up on."""
        hold = self.config.approach.signal_hold_s
        live = [
            c
            for c in self.contacts.values()
            if now_s - c.last.time_s <= hold
            and c.approaches < MAX_APPROACHES
            and now_s >= c.retry_after_s
        ]
        return min(live, key=lambda c: c.last_m) if live else None

    def _watch_for_signal(self, now_s: float) -> bool:
        """Start an approach to a transmitter within approach range, or one being passed by.

        The paper approaches at 35 m; a transmitter between two lines may never come that
        close (lines are 2·range − overlap apart), so a tracked signal that starts to fade
        again is approached too: the vehicle has passed its closest point.
        """
        c = self._fresh_contact(now_s)
        if c is None:
            return False
        sensor = self.config.sensor
        d = c.last_m
        passing = (
            self.phase in (Phase.SEARCH, Phase.HOLES)
            and c.closest_m <= sensor.track_range_m
            and d > c.closest_m + max(PASSING_MARGIN_M, PASSING_SHARE * c.closest_m)
        )
        if d > sensor.approach_range_m and not passing:
            return False
        if self.phase is Phase.SEARCH:
            self.leave_tau_s = self._need_plan().gen.path_time_s
        self._start_approach(c, now_s)
        why = "passing by" if passing else "in approach range"
        self._goto(Phase.APPROACH, now_s, f"channel {c.channel} at {d:.1f} m, {why}")
        self._approach_reading(c.last)
        return True

    def _start_approach(self, c: Contact, now_s: float) -> None:
        c.approaches += 1
        # Re-arm the passing-by trigger: the closest reading is learnt again from here on.
        c.closest_m = c.last_m
        self.approach = Approach(channel=c.channel, started_s=now_s)

    def _tick_search(self, now_s: float, readings: list[ArvaReading]) -> None:
        if self._watch_for_signal(now_s):
            self._tick_approach(now_s, [])
            return
        plan = self._need_plan()
        self._send(plan.gen.follow(plan.trajectory))
        if plan.gen.path_time_s >= plan.trajectory.duration_s and plan.gen.finished:
            self.leave_tau_s = plan.trajectory.duration_s
            self._pattern_flown(now_s)

    # --- approach: flux following (eq. 8–10) ----------------------------------------------------

    def _approach_reading(self, r: ArvaReading) -> None:
        """Take one reading of the locked channel: its distance and the flux axis's sign.

        The sign points toward where a dipole fit of the readings so far puts the transmitter
        (from a handful of readings it is within a few metres even at 40 m; the fit runs in the
        background and its newest result is used); before there is one, it keeps the previous
        direction, or the vehicle's motion at first (the distance has been falling along it).
        Distances are full-field equivalents (eq. 7 from eq. 6).
        """
        a = self._need_approach()
        u = r.flux_ned
        d = full_field_distance(r)
        heard = self.record.readings.get(r.channel, [])
        if len(heard) >= COARSE_FIT_READINGS and d > self.config.sensor.found_range_m:
            window, warm = list(heard[-COARSE_FIT_WINDOW:]), a.guess
            range_m = self.config.sensor.range_m
            self.background.submit(
                f"guess-{a.channel}",
                self.now_s,
                lambda: fit_dipole(
                    window,
                    max_distance_m=range_m,
                    min_readings=COARSE_FIT_READINGS,
                    warm_start=warm,
                ),
            )
        if a.guess is not None:
            to = [g - p for g, p in zip(a.guess.pos_ned_m, r.pos_ned_m, strict=True)]
        elif a.direction is not None:
            to = list(a.direction)
        else:
            to = list(self.link.telemetry.vel_ned_m_s)
        sign = 1.0 if u[0] * to[0] + u[1] * to[1] + u[2] * to[2] >= 0 else -1.0
        a.direction = (u[0] * sign, u[1] * sign, u[2] * sign)
        if d < a.best_m - STALL_PROGRESS_M:
            a.best_m = d
            a.readings_without_progress = 0
        else:
            a.readings_without_progress += 1
        a.last_distance_m = d
        a.last_reading_s = r.time_s

    def _tick_approach(self, now_s: float, readings: list[ArvaReading]) -> None:
        a = self._need_approach()
        ready, guess = self.background.take(f"guess-{a.channel}", now_s)
        if ready:
            a.guess = guess
        cfg = self.config.approach
        own = [r for r in readings if r.has_signal and r.channel == a.channel]
        for r in own:
            self._approach_reading(r)
        if not own:
            other = self._fresh_contact(now_s)
            if (
                other is not None
                and other.channel != a.channel
                and other.last.time_s > a.last_reading_s
            ):
                # The receiver locked on another, stronger transmitter: follow that one.
                self._start_approach(other, now_s)
                self._approach_reading(other.last)
                a = self._need_approach()
        n, e, d = self._position()
        at_floor = d >= self._floor_down(n, e) - 0.3
        # At the terrain offset and no longer getting closer: close by, a deep burial (the
        # fine search takes over); farther, the flux runs steeply into the snow, as beside an
        # upright transmitter, and following it only crawls.
        stuck = at_floor and a.readings_without_progress >= STALL_READINGS
        found = a.last_distance_m <= self.config.sensor.found_range_m
        if found or (stuck and a.best_m <= STALL_MAX_DISTANCE_M):
            self._start_fine_search(
                now_s, "found range" if found else "closest at the terrain offset"
            )
            return
        if now_s - a.started_s > MAX_APPROACH_S:
            self._abandon(now_s, "approach took too long")
            return
        silent_s = now_s - a.last_reading_s
        if a.last_distance_m < FINE_RANGE_M:
            a.by_fit = False  # the three-antenna fine phase: the flux leads again
        elif stuck or silent_s > cfg.signal_hold_s:
            a.by_fit = True
        guess = self._usable_guess(a)
        if a.by_fit and guess is not None and silent_s <= cfg.signal_hold_s + BY_FIT_SILENCE_S:
            # Navigate by the fit: where the readings so far put the transmitter. Beside an
            # upright transmitter the flux is near vertical, and the coarse phase's two
            # horizontal antennas hear so little that it reads "no signal" at 15 m; within
            # 5 m the fine phase hears it again.
            vn, ve, vd = self._toward(guess, n, e, d)
        elif silent_s <= cfg.signal_hold_s:
            # Following the flux (eq. 8); a short silence bridged with the last reliable reading.
            speed = min(
                max(cfg.speed_gain_per_s * a.last_distance_m, cfg.min_speed_m_s),
                cfg.max_speed_m_s,
            )
            vn, ve, vd = (c * speed for c in a.direction or (0.0, 0.0, 0.0))
        else:
            self._abandon(now_s, f"signal lost for {cfg.signal_hold_s:g} s")
            return
        # Eq. (9–10): never closer to the terrain plane than the offset.
        vd = min(vd, self._max_descent(n, e, d, vn, ve))
        self._send(self._need_plan().gen.track_velocity((vn, ve, vd)))

    @staticmethod
    def _usable_guess(a: Approach) -> VictimEstimate | None:
        """The approach's dipole fit, if it locates the transmitter well enough to fly to."""
        g = a.guess
        good = (
            g is not None
            and g.method == "dipole-fit"
            and g.uncertainty_m <= BY_FIT_MAX_UNCERTAINTY_M
        )
        return g if good else None

    def _toward(self, guess: VictimEstimate, n: float, e: float, d: float) -> Vec3:
        """Velocity toward a fitted transmitter position, down to the terrain offset."""
        cfg = self.config.approach
        gn, ge, gd = guess.pos_ned_m
        dn, de = gn - n, ge - e
        dh = math.hypot(dn, de)
        speed = min(
            max(cfg.speed_gain_per_s * math.hypot(dh, gd - d), cfg.min_speed_m_s), cfg.max_speed_m_s
        )
        vn, ve = (dn / dh * speed, de / dh * speed) if dh > 0.05 else (0.0, 0.0)
        vd = min(cfg.max_speed_m_s, self._max_descent(n, e, d, vn, ve))
        return vn, ve, vd

    def _abandon(self, now_s: float, why: str) -> None:
        a = self._need_approach()
        c = self.contacts.get(a.channel)
        if c is not None:
            # Tried again later (when heard again, from elsewhere), not at once.
            c.retry_after_s = now_s + RETRY_AFTER_S
        self.approach = None
        self._start_rejoin(now_s, why)

    # --- fine search: bracket the strongest reading at constant height ---------------------------

    def _start_fine_search(self, now_s: float, why: str) -> None:
        """Bracket around where the readings put the transmitter (a fit, in the background),
        or around here if that is more than 5 m away or there are too few readings."""
        a = self._need_approach()
        n, e, d = self._position()
        a.fine_height_d = d
        a.fine_started_s = now_s
        a.fine_points = []
        readings = list(self.record.readings.get(a.channel, []))
        if len(readings) >= 6:
            self.background.submit("centre", now_s, lambda: fit_dipole(readings))
            a.fine_centring = True
        else:
            self._bracket(a, (n, e))
        self._goto(Phase.FINE_SEARCH, now_s, why)
        self._tick_fine_search(now_s, [])

    def _bracket(self, a: Approach, centre: tuple[float, float]) -> None:
        w = self.config.approach.fine_search_half_width_m
        cn, ce = centre
        a.fine_points = [(cn + w, ce), (cn - w, ce), (cn, ce), (cn, ce + w), (cn, ce - w), (cn, ce)]
        a.fine_height_d = min(a.fine_height_d, self._floor_down(cn, ce))

    def _hold(self) -> None:
        """Brake to a hover (while a result is awaited)."""
        self._send(self._need_plan().gen.track_velocity((0.0, 0.0, 0.0)))

    def _tick_fine_search(self, now_s: float, readings: list[ArvaReading]) -> None:
        a = self._need_approach()
        n, e, d = self._position()
        if a.fine_centring:
            ready, guess = self.background.take("centre", now_s)
            if not ready:
                self._hold()
                return
            a.fine_centring = False
            here = (n, e)
            near = math.dist(guess.pos_ned_m[:2], here) < 5.0
            self._bracket(a, (guess.pos_ned_m[0], guess.pos_ned_m[1]) if near else here)
        speed = self.config.approach.fine_search_speed_m_s
        while a.fine_points:
            tn, te = a.fine_points[0]
            if math.hypot(tn - n, te - e) > WAYPOINT_REACHED_M:
                break
            a.fine_points.pop(0)
        if not a.fine_points or now_s - a.fine_started_s > MAX_FINE_SEARCH_S:
            self._locate(now_s)
            return
        tn, te = a.fine_points[0]
        dn, de = tn - n, te - e
        dist = math.hypot(dn, de)
        # Slow down into each point (sqrt profile), constant height.
        v = min(speed, math.sqrt(2.0 * 0.5 * dist) + 0.05)
        vn, ve = dn / dist * v, de / dist * v
        # Constant height, but on a slope never below the floor on the uphill side.
        vd = min(FLOOR_GAIN_PER_S * (a.fine_height_d - d), self._max_descent(n, e, d, vn, ve))
        self._send(self._need_plan().gen.track_velocity((vn, ve, vd)))

    def _locate(self, now_s: float) -> None:
        """Found: mark the channel on the receiver now, estimate in the background."""
        a = self._need_approach()
        tm = self.link.telemetry
        readings = list(self.record.readings.get(a.channel, []))
        h_acc, v_acc = tm.gps_h_acc_m, tm.gps_v_acc_m
        self.background.submit("locate", now_s, lambda: locate(readings, h_acc, v_acc))
        self.found_channels.add(a.channel)
        self.contacts.pop(a.channel, None)
        self.link.command(
            mavlink.MAV_CMD_USER_1, a.channel, component=mavlink.MAV_COMP_ID_PERIPHERAL
        )
        self._goto(Phase.MARK, now_s, f"victim {len(self.victims) + 1} found, locating")
        self._tick_mark(now_s, [])

    def _located(self, now_s: float, estimate: VictimEstimate, baseline: VictimEstimate) -> None:
        a = self._need_approach()
        g = geodetic_from_ned(self._need_site().origin, *estimate.pos_ned_m)
        found_s = self.phase_since_s
        victim = FoundVictim(len(self.victims) + 1, a.channel, estimate, baseline, found_s, g)
        self.victims.append(victim)
        self._changed()
        self.link.statustext(
            f"VICTIM {victim.id} {g.lat_deg:.6f} {g.lon_deg:.6f} +-{estimate.uncertainty_m:.1f}m",
            mavlink.MAV_SEVERITY_ALERT,
        )
        log.info(
            "victim %d (channel %d) at %s ± %.2f m (%d readings)",
            victim.id,
            a.channel,
            tuple(round(c, 2) for c in estimate.pos_ned_m),
            estimate.uncertainty_m,
            estimate.n_readings,
        )

    def _tick_mark(self, now_s: float, readings: list[ArvaReading]) -> None:
        self._hold()
        a = self._need_approach()
        if not self.victims or self.victims[-1].channel != a.channel:
            ready, result = self.background.take("locate", now_s)
            if not ready:
                return
            self._located(now_s, *result)
        result = self.link.command_result(mavlink.MAV_CMD_USER_1)
        if result is None and now_s - self.phase_since_s < MARK_TIMEOUT_S:
            return
        self.victims[-1].marked = result == mavlink.MAV_RESULT_ACCEPTED
        if not self.victims[-1].marked:
            log.warning(
                "marking channel %d on the receiver failed (%s)", self.victims[-1].channel, result
            )
        self.approach = None
        expected = self.config.expected_victims
        if expected and len(self.victims) >= expected:
            self.outcome = Outcome.ALL_FOUND
            self._goto(Phase.RETURN, now_s, f"all {len(self.victims)} expected victims found")
            return
        self._start_rejoin(now_s, "marked")

    # --- rejoin and return -----------------------------------------------------------------------

    def _start_rejoin(self, now_s: float, why: str) -> None:
        if self.hole_passes is not None:
            self._goto(Phase.HOLES, now_s, why)
        else:
            self._goto(Phase.REJOIN, now_s, why)

    def _tick_rejoin(self, now_s: float, readings: list[ArvaReading]) -> None:
        if self._watch_for_signal(now_s):
            self._tick_approach(now_s, [])
            return
        plan = self._need_plan()
        self._send(plan.gen.goto(plan.trajectory.state_at(self.leave_tau_s)))
        if plan.gen.finished:
            plan.gen.start_following(plan.trajectory, self.leave_tau_s)
            self._goto(Phase.SEARCH, now_s, "back on the pattern")

    # --- the end of the pattern: coverage, holes ------------------------------------------

    def flown_coverage(self) -> Coverage | None:
        """Coverage of the area by the track the vehicle reported so far."""
        if self.site is None or not self.record.track:
            return None
        site = self.site
        return flown_coverage(
            site.area,
            site.terrain,
            site.origin.alt_m,
            np.asarray(self.record.track, dtype=float),
            np.asarray(self.record.listening, dtype=bool),
            self.config.detection,
        )

    def _pattern_flown(self, now_s: float) -> None:
        """The pattern (or the holes) flown: measure the coverage of the reported track."""
        self.pattern_done = True
        self._submit_coverage("coverage", now_s)
        self._goto(
            Phase.ASSESS, now_s, "pattern flown" if self.hole_passes is None else "holes flown"
        )
        self._tick_assess(now_s, [])

    def _tick_assess(self, now_s: float, readings: list[ArvaReading]) -> None:
        """Hover until the coverage is measured; then fly what is left, or go home."""
        self._hold()
        ready, cov = self.background.take("coverage", now_s)
        if not ready:
            return
        self.coverage = cov
        holes = cov.holes if cov is not None else ()
        battery = self.link.telemetry.battery_remaining_pct
        if holes and self.hole_passes is None and (battery < 0 or battery >= HOLES_MIN_BATTERY_PCT):
            self.hole_passes = self._plan_hole_passes(cov)
            why = f"{len(holes)} holes left, {len(self.hole_passes) // 2} passes"
            self._goto(Phase.HOLES, now_s, why)
            return
        self.hole_passes = None
        if holes:
            self.outcome = Outcome.INCOMPLETE
            why = f"{len(holes)} holes left ({sum(h.area_m2 for h in holes):.0f} m²)"
        else:
            self.outcome = Outcome.AREA_COVERED
            why = "the whole area covered"
        self._goto(Phase.RETURN, now_s, why)

    def _plan_hole_passes(self, cov: Coverage | None) -> list[tuple[float, float]]:
        """Straight passes through every hole, along its long axis, nearest first.

        A hole wider than a line spacing gets parallel passes a spacing apart. Returned as
        consecutive (start, end) points, north/east metres.
        """
        if cov is None:
            return []
        spacing = self.config.line_spacing_m
        passes: list[tuple[np.ndarray, np.ndarray]] = []
        for hole in cov.holes:
            pts = np.asarray(hole.polygon_ne_m, dtype=float)
            centre = np.asarray(hole.centre_ne_m, dtype=float)
            rel = pts - centre
            _, vecs = np.linalg.eigh(rel.T @ rel + 1e-9 * np.eye(2))
            major, minor = vecs[:, 1], vecs[:, 0]
            along = rel @ major
            across = rel @ minor
            k = max(1, math.ceil((float(across.max() - across.min())) / spacing))
            offsets = (np.arange(k) - 0.5 * (k - 1)) * spacing
            lo = float(along.min()) - HOLE_PASS_EXTENSION_M
            hi = float(along.max()) + HOLE_PASS_EXTENSION_M
            for off in offsets:
                base = centre + off * minor
                passes.append((base + lo * major, base + hi * major))
        here = np.asarray(self._position()[:2])
        points: list[tuple[float, float]] = []
        while passes:
            i = min(
                range(len(passes)),
                key=lambda j: min(
                    np.linalg.norm(passes[j][0] - here), np.linalg.norm(passes[j][1] - here)
                ),
            )
            a, b = passes.pop(i)
            if np.linalg.norm(b - here) < np.linalg.norm(a - here):
                a, b = b, a
            points += [(float(a[0]), float(a[1])), (float(b[0]), float(b[1]))]
            here = b
        return points

    def _tick_holes(self, now_s: float, readings: list[ArvaReading]) -> None:
        if self._watch_for_signal(now_s):
            self._tick_approach(now_s, [])
            return
        gen = self._need_plan().gen
        passes = self.hole_passes or []
        if not passes:
            self._pattern_flown(now_s)
            return
        n, e = passes[0]
        target = State(
            (n, e, self._terrain_down(n, e) - self.config.pattern.altitude_m),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
        )
        self._send(gen.goto(target))
        if gen.finished:
            passes.pop(0)

    def _tick_return(self, now_s: float, readings: list[ArvaReading]) -> None:
        gen = self._need_plan().gen
        hn, he, _ = self.link.telemetry.home_ned_m or (0.0, 0.0, 0.0)
        alt = self.config.pattern.altitude_m
        target = State((hn, he, self._terrain_down(hn, he) - alt), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._send(gen.goto(target))
        if gen.finished:
            self._goto(Phase.LAND, now_s, "home")
            self.link.set_mode(LAND)

    def _tick_land(self, now_s: float, readings: list[ArvaReading]) -> None:
        tm = self.link.telemetry
        if tm.custom_mode not in (GUIDED, LAND):
            self.fail(
                Outcome.ABORTED_FAILSAFE,
                now_s,
                f"vehicle left LAND (mode {tm.custom_mode})",
                Fault.MODE_CHANGED,
            )
            return
        if (
            tm.custom_mode != LAND
            and now_s - self.link.pending[mavlink.MAV_CMD_DO_SET_MODE].sent_s > 2.0
        ):
            self.link.set_mode(LAND)
        if not tm.armed and tm.landed_state in (0, mavlink.MAV_LANDED_STATE_ON_GROUND):
            self.mission_end_s = now_s
            self._goto(Phase.DONE, now_s, "landed and disarmed")

    def _tick_done(self, now_s: float, readings: list[ArvaReading]) -> None:
        return

    def _tick_aborted(self, now_s: float, readings: list[ArvaReading]) -> None:
        """The vehicle flies its safe action; wait (bounded) until it has disarmed."""
        tm = self.link.telemetry
        if not tm.armed:
            self.mission_end_s = now_s
            self._goto(Phase.DONE, now_s, "vehicle disarmed after the abort")
        elif now_s - self.phase_since_s > ABORT_WAIT_S:
            self._goto(Phase.DONE, now_s, f"vehicle still armed after {ABORT_WAIT_S:g} s")
