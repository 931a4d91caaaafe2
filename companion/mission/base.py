"""What every phase of the mission shares: its state, the transitions, the setpoint stream
(with its near-floor taper), the terrain floor, the faults and the saved state.
"""

import dataclasses
import functools
import logging
import math
import uuid
from collections.abc import Callable
from typing import TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.background import Background
from companion.config import SearchConfig
from companion.coverage import Pattern
from companion.errors import CompanionError
from companion.flown import Coverage, flown_coverage, flown_fraction
from companion.localise import full_field_distance
from companion.mission.model import (
    DEFAULT_GUID_TIMEOUT_S,
    FLOOR_ACCEL_SHARE,
    FLOOR_GAIN_PER_S,
    FLUX_ARROW_SPACING_M,
    NEAR_FLOOR_M,
    SNOW_CLEARANCE_M,
    Approach,
    Contact,
    MissionRecord,
    Phase,
    Plan,
    Site,
    Vec3,
)
from companion.outcome import Fault, Outcome
from companion.resume import MissionState, config_digest
from companion.supervise import Departure, Supervisor
from companion.trajectory import PathTrajectory, SetpointGenerator, State
from companion.vehicle import RTL, ArvaReading, VehicleLink
from companion.victim import FoundVictim

log = logging.getLogger("companion.mission")
_M = TypeVar("_M")


class MissionBase:
    """The mission's state and what every phase uses; the phases are mixins of it."""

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
        # An identity, not a model's draw: it names the search in its logs and its saved state.
        self.search_id = (resume.search_id if resume is not None else "") or uuid.uuid4().hex[:12]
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
        # A resumed search's victims are its from the start: a flight that fails before it
        # takes off still reports them (the receiver is told again once in the air).
        self.victims: list[FoundVictim] = (
            [dataclasses.replace(v) for v in resume.victims] if resume is not None else []
        )
        self.found_channels: set[int] = {v.channel for v in self.victims}
        self._restored = False
        """Whether a resumed search has taken over its saved state (in the air)."""
        self.clock_is_another = False
        """A take-over refused because the vehicle is not the saved search's: its clock is not
        the one the search's times are on (the report ends where the earlier flight did)."""
        self.record = MissionRecord()
        self.site: Site | None = None
        self._ground_plan: tuple[Pattern, PathTrajectory] | None = None
        self.plan: Plan | None = None
        self.yaw_rad = 0.0
        self.leave_tau_s = 0.0
        self.approach: Approach | None = None
        self.mission_start_s: float | None = resume.mission_start_s if resume is not None else None
        self.mission_end_s: float | None = None
        self.last_heartbeat_s = -math.inf
        self.streams_asked = False
        self.home_asked_s = -math.inf
        """When HOME_POSITION was last asked for (vehicle time)."""
        self.contacts: dict[int, Contact] = {}
        self.supervisor = Supervisor()
        self.last_sent: State | None = None
        self._sent_s = -math.inf
        self.coverage: Coverage | None = None
        self._coverage_so_far = 0.0
        self.final_coverage: float | None = None
        """The coverage of the whole track, once the flight is over: the display's last word,
        and the report's figure."""
        self.measure_progress = True
        """Measure the coverage so far for ``coverage_progress`` (the runner clears it when no
        display shows it)."""
        self._progress_s = -math.inf
        self.hole_passes: list[tuple[float, float]] | None = None
        """The points still to fly through the holes (None: the holes are not being flown)."""
        self.link_out_since_s: float | None = None
        """When the hold for a silent link began (None: the vehicle is heard)."""
        self._heard_tick_s = -math.inf
        """The last tick with a fresh position from the vehicle."""
        self._heard_position_s = -math.inf
        """That position's own time."""

    def _generator(self, start: State, trajectory: PathTrajectory) -> SetpointGenerator:
        """A setpoint generator from ``start``, in the frame of the pattern's lines."""
        return SetpointGenerator(
            self.config.limits, self.period_s, start, frame_yaw_rad=trajectory.frame_yaw_rad
        )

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

    def _goto(self, phase: Phase, now_s: float, why: str = "") -> None:
        log.info("%7.2f s  %s → %s  %s", now_s, self.phase.value, phase.value, why)
        self.record.transitions.append((now_s, self.phase.value, phase.value, why))
        self.phase = phase
        self.phase_since_s = now_s
        if self.done:
            self._announce_end()
        self._changed()

    def state(self) -> MissionState:
        """What another companion needs to take over this search (see companion.resume).

        A resumed search that has not taken off yet has done nothing of the search: its state
        is still the one it was resumed from, so that a flight that fails before take-off (no
        vehicle heard, a refused arming) leaves the saved state as it found it.
        """
        if self.resume is not None and not self._restored:
            return self.resume
        return MissionState(
            phase=self.phase.value,
            start_ne_m=self.start_ne_m,
            leave_tau_s=self.leave_tau_s,
            pattern_done=self.pattern_done,
            mission_start_s=self.mission_start_s,
            victims=tuple(dataclasses.replace(v) for v in self.victims),  # a snapshot
            config_digest=config_digest(self.config),
            search_id=self.search_id,
            vehicle_boot_unix_s=self.link.telemetry.boot_unix_s,
        )

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change(self.state())

    def _announce_search(self) -> None:
        """Name the search on the ground (and in the log), once its plan is made: every log of
        one search, its take-overs' too, says the same name ("SEARCH 1f0c... RESUMED")."""
        resumed = " RESUMED" if self.resume is not None else ""
        self.link.statustext(f"SEARCH {self.search_id}{resumed}", mavlink.MAV_SEVERITY_INFO)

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
        """The lowest the vehicle may go (eq. 9–10): the terrain plane + the floor offset
        (offset_to_plane, or more for a vehicle unsure of its height)."""
        return self._terrain_down(n, e) - self.config.floor_offset_m

    def _max_descent(self, n: float, e: float, d: float, vn: float, ve: float) -> float:
        """The fastest descent (down velocity, m/s) that stays above the floor (eq. 9–10).

        Closes the gap to the floor as a square-root controller does (ArduPilot's
        sqrt_controller: FLOOR_GAIN_PER_S near it, farther the speed it can still stop from
        at FLOOR_ACCEL_SHARE of the vertical acceleration limit), and feeds forward how fast
        the floor rises under the horizontal velocity (vn, ve) m/s: without it, flying uphill
        on a slope sinks below the floor by slope · speed / gain. (With the gap closed
        linearly, a descent at 1.5 m/s up a 30° slope could not stop in time: 0.74 m above
        the snow, TOO_LOW.)
        """
        floor = self._floor_down(n, e)
        gap = floor - d
        k = FLOOR_GAIN_PER_S
        a = FLOOR_ACCEL_SHARE * self.config.limits.vertical_accel_m_s2
        linear = a / (k * k)
        closing = k * gap if gap <= linear else math.sqrt(2.0 * a * (gap - 0.5 * linear))
        return closing + (self._floor_down(n + vn, e + ve) - floor)

    def _floor_limited(self, vd: float, vn: float, ve: float) -> float:
        """``vd`` (down, m/s) limited so that neither the vehicle nor the setpoint sinks
        below the floor (eq. 9–10).

        The vehicle lags its setpoints (more so over a link with latency): bounded by the
        reported height alone, the commanded height would go on down below the floor, and
        the autopilot follows the command.
        """
        n, e, d = self._position()
        vd = min(vd, self._max_descent(n, e, d, vn, ve))
        plan = self.plan
        if plan is not None:
            cn, ce, cd = plan.gen.state.pos_ned_m
            vd = min(vd, self._max_descent(cn, ce, cd, vn, ve))
        return vd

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
        """Stream one setpoint, none whose feed-forward could carry the vehicle into the snow.

        Should the stream stall, ArduCopter flies on along the last target's velocity and
        acceleration until GUID_TIMEOUT (the vehicle's parameter; 3 s by default), and then
        brakes to the target where it got to, overshooting it by the braking distance of its
        descent (at most the descent limit, braked at half the vertical acceleration limit, as
        AC_PosControl's shaping does). So the
        downward velocity and acceleration sent are scaled, where needed, so that flown for
        that long and braked they stay :data:`SNOW_CLEARANCE_M` above the snow; and within
        :data:`NEAR_FLOOR_M` above the floor they taper to zero at it. The position target
        itself is Ruckig's, unchanged; both scalings are continuous, so the stream never jumps.
        (A 10 s outage in a descent at 1 m/s, 6.7 m up, put the vehicle on the snow when the
        braking was left out.)
        """
        self.last_sent = s
        self._sent_s = self.now_s
        vel, acc = s.vel_ned_m_s, s.acc_ned_m_s2
        n, e, d = s.pos_ned_m
        if self.site is not None and (vel[2] > 0.0 or acc[2] > 0.0):
            vz, az = max(vel[2], 0.0), max(acc[2], 0.0)
            floor = self._floor_down(n, e)
            k = min(max((floor - d) / NEAR_FLOOR_M, 0.0), 1.0)
            timeout = self.link.telemetry.params.get("GUID_TIMEOUT", DEFAULT_GUID_TIMEOUT_S)
            ahead = self._terrain_down(n + vel[0] * timeout, e + vel[1] * timeout)
            ground = min(self._terrain_down(n, e), ahead)  # uphill, the snow comes closer
            room = max(ground - SNOW_CLEARANCE_M - d, 0.0)
            kv, ka = self._stall_shares(k, vz, az, timeout, room)
            vel = (vel[0], vel[1], vel[2] * kv if vel[2] > 0.0 else vel[2])
            acc = (acc[0], acc[1], acc[2] * ka if acc[2] > 0.0 else acc[2])
        self.link.setpoint(s.pos_ned_m, vel, acc, self.yaw_rad)

    def _stall_shares(
        self, k: float, vz: float, az: float, timeout: float, room: float
    ) -> tuple[float, float]:
        """The shares (at most ``k``) of the downward velocity and acceleration feed-forward
        that, should the stream stall, stop the vehicle within ``room``: flown on for
        GUID_TIMEOUT, then braked from as fast as the descent limit at half the vertical
        acceleration limit, as ArduCopter's position shaping closes the gap.

        The acceleration goes first, the velocity only when it alone would not stop in time:
        the velocity's share then depends only on the room left, which changes no faster than
        the vehicle descends, so the stream never jumps. The braking is taken at its longest.
        """
        lim = self.config.limits
        room = max(room - lim.descent_m_s**2 / lim.vertical_accel_m_s2, 0.0)
        by_vel = k * vz * timeout
        if by_vel >= room:
            return (k * room / by_vel if by_vel > 0.0 else k), 0.0
        by_acc = k * 0.5 * az * timeout**2
        if by_acc > room - by_vel:
            return k, k * (room - by_vel) / by_acc
        return k, k

    def _hold(self) -> None:
        """Brake to a hover (while a result is awaited)."""
        self._send(self._need_plan().gen.track_velocity((0.0, 0.0, 0.0)))

    def flown_coverage(self, site: Site | None = None) -> Coverage | None:
        """Coverage of ``site``'s area (default: the mission's) by the track the vehicle
        reported so far; with no track yet, the whole area is the one hole. None: no site."""
        return self._measure_flown(flown_coverage, site)

    def flown_fraction(self, site: Site | None = None) -> float | None:
        """:meth:`flown_coverage`'s fraction alone (no holes: a tenth of the work)."""
        return self._measure_flown(flown_fraction, site)

    def _measure_flown(self, measure: Callable[..., _M], site: Site | None) -> _M | None:
        site = site or self.site
        if site is None:
            return None
        track, listening = self.record.track_arrays()
        return measure(
            site.area, site.terrain, site.origin.alt_m, track, listening, self.config.detection
        )

    def _submit_coverage(self, job: str, now_s: float, fraction_only: bool = False) -> None:
        """Measure the coverage of the track so far in the background: a :class:`Coverage`,
        or with ``fraction_only`` its fraction alone (no holes: a tenth of the work)."""
        site, model = self._need_site(), self.config.detection
        track, listening = self.record.track_arrays()
        measure = flown_fraction if fraction_only else flown_coverage
        self.background.submit(
            job,
            now_s,
            functools.partial(
                measure, site.area, site.terrain, site.origin.alt_m, track, listening, model
            ),
        )

    # --- provided by the phases -----------------------------------------------------
    # Each is implemented by the phase module named beside it; declared here so that the
    # phases, mixins of this class, can hand over to one another.

    def _approach_reading(self, r: ArvaReading) -> None:
        raise NotImplementedError  # ApproachPhases

    def _fresh_contact(self, now_s: float) -> Contact | None:
        raise NotImplementedError  # SearchPhases

    def _pattern_flown(self, now_s: float) -> None:
        raise NotImplementedError  # EndingPhases

    def _start_approach(self, c: Contact, now_s: float) -> None:
        raise NotImplementedError  # SearchPhases

    def _start_fine_search(self, now_s: float, why: str) -> None:
        raise NotImplementedError  # LocatePhases

    def _start_rejoin(self, now_s: float, why: str) -> None:
        raise NotImplementedError  # SearchPhases

    def _tick_approach(self, now_s: float, readings: list[ArvaReading]) -> None:
        raise NotImplementedError  # ApproachPhases

    def _tick_transit(self, now_s: float, readings: list[ArvaReading]) -> None:
        raise NotImplementedError  # SearchPhases

    def _watch_for_signal(self, now_s: float) -> bool:
        raise NotImplementedError  # SearchPhases

    def _link_out(self, now_s: float) -> bool:
        raise NotImplementedError  # LinkHold
