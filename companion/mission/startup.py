"""Start-up: connect, wait for a healthy vehicle, plan on the ground, GUIDED, arm, take off;
or take over a vehicle already in the air (a restarted companion, ``fly --resume``).
"""

import functools
import logging
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import AvalancheError
from companion import detection
from companion.coverage import plan_pattern
from companion.errors import CompanionError
from companion.mission.base import MissionBase
from companion.mission.model import (
    ARM_TIMEOUT_S,
    HEALTHY_TIMEOUT_S,
    TAKEOFF_EVIDENCE_S,
    TAKEOFF_MIN_BATTERY_PCT,
    TAKEOFF_RISING_M,
    TAKEOFF_RISING_M_S,
    TAKEOFF_TIMEOUT_S,
    TAKEOFF_TOLERANCE_M,
    TAKEOVER_HEIGHT_M,
    Phase,
    Plan,
    Site,
)
from companion.outcome import Fault, Outcome
from companion.trajectory import State, plan_trajectory
from companion.vehicle import COMMAND_ATTEMPTS, GUIDED, LAND, NOT_ANSWERED, RTL, ArvaReading

log = logging.getLogger("companion.mission")

HOME_RETRY_S = 2.0
BOOT_TIME_WAIT_S = 5.0
"""How long a take-over waits for the vehicle's boot time (SYSTEM_TIME) before it goes on
without (on the vehicle's clock alone, to tell a restarted vehicle)."""
_ONE_FLIGHT = "a take-over continues one flight (start a new search with fly, without --resume)"
BOOT_SLACK_S = 5.0
"""Two boot times this far apart are two boots (one boot's wanders by the GNSS clock's
corrections, milliseconds)."""
"""HOME_POSITION is asked for again this often (vehicle seconds) until it comes."""
WARM_UP_ABOVE_M = 2.0
"""Detection radii are computed on the ground up to this far above the pattern's height."""


class StartupPhases(MissionBase):
    """See the module doc."""

    def ask_for_streams(self) -> None:
        """Ask the autopilot for the telemetry the mission flies on, at its rates.

        ArduCopter streams little by default (its ``SRn_*`` rates) and nothing that carries its
        clock: until it has been asked, the companion does not know the vehicle's time.
        """
        rate = self.config.control_rate_hz
        for msg_id, hz in (
            (mavlink.MAVLINK_MSG_ID_ATTITUDE, 50.0),
            (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate),
            (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0),
            (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0),
            (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 2.0),
            (mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0.5),
            (mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 5.0),
            # Whether the EKF uses GPS: ArduCopter sends it only in its EXTRA3 stream, which
            # is off on a port nobody configured.
            (mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 1.0),
        ):
            self.link.request_interval(msg_id, hz)
        self.streams_asked = True

    def _tick_connect(self, now_s: float, readings: list[ArvaReading]) -> None:
        link = self.link
        if not link.telemetry.heartbeat_seen:
            return
        if not link.telemetry.clock_known:
            # Nothing is timed before the vehicle's clock is known (``now_s`` is not the
            # vehicle's time yet): ask for the streams that carry it, and wait for them. The
            # runner asks again each wall second until they come.
            if not self.streams_asked:
                self.ask_for_streams()
            return
        self.ask_for_streams()
        link.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        if self.resume is not None:
            # When the vehicle booted: a take-over must know whether it was restarted since.
            link.request_message(mavlink.MAVLINK_MSG_ID_SYSTEM_TIME)
        self.home_asked_s = now_s
        link.request_parameters()
        self._goto(Phase.WAIT_HEALTHY, now_s, "heartbeat, vehicle clock")

    def _health(self, now_s: float) -> list[tuple[str, bool]]:
        """What a search needs before take-off, each by the name said when it is missing."""
        tm = self.link.telemetry
        needs = [
            ("GPS fix", tm.gps_fix >= 3),
            ("EKF position (EKF_STATUS_REPORT)", tm.ekf_ok),
            ("position (LOCAL_POSITION_NED)", tm.pos_ned_m is not None),
            ("home position", tm.origin is not None),
            ("ARVA receiver (component 158) heard", tm.receiver_seen),
        ]
        r = self.resume
        if r is not None and r.vehicle_boot_unix_s is not None:
            # For a while: a vehicle that does not send it is taken over on its clock alone.
            waited = now_s - self.phase_since_s >= BOOT_TIME_WAIT_S
            needs.append(("vehicle boot time (SYSTEM_TIME)", tm.boot_unix_s is not None or waited))
        return needs

    def _tick_wait_healthy(self, now_s: float, readings: list[ArvaReading]) -> None:
        tm = self.link.telemetry
        origin = tm.origin
        missing = [what for what, ok in self._health(now_s) if not ok]
        if not missing and origin is not None:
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
            self._announce_search()
            # The detection radius of every height band the search flies at, beside the loop
            # and never taken: coverage in the air then only looks them up.
            highest = self.config.pattern.altitude_m + WARM_UP_ABOVE_M
            warm = functools.partial(detection.warm_up, self.config.detection, highest)
            self.background.submit("warm-up", now_s, warm)
            if self._airborne() and tm.custom_mode in (RTL, LAND):
                # Its own failsafe (or a pilot, or the last companion's safe action) is bringing
                # it down or home: that is not ours to undo.
                why = f"the vehicle is flying its own {'RTL' if tm.custom_mode == RTL else 'LAND'}"
                self.fail(Outcome.ERROR, now_s, f"not taking over: {why}", Fault.MODE_CHANGED)
                return
            restarted = self._restarted_since_saved()
            if restarted is not None:
                # Not this search's vehicle: nothing of it is taken over, and one in the air is
                # brought home (left hovering, it would wait for a companion that is not coming).
                self.clock_is_another = True
                action = RTL if self._airborne() else None
                self.fail(Outcome.ERROR, now_s, restarted, Fault.WRONG_VEHICLE, action)
                return
            battery = tm.battery_remaining_pct
            if not self._airborne() and 0 <= battery < TAKEOFF_MIN_BATTERY_PCT:
                self._error(
                    now_s,
                    f"not taking off: battery at {battery} % "
                    f"(at least {TAKEOFF_MIN_BATTERY_PCT} % to search)",
                )
                return
            if self._airborne():
                # A vehicle already flying (a companion restarted mid-search): take it over,
                # never take off again or land it in the debris.
                self.taking_over = True
                if tm.custom_mode == GUIDED:
                    self._take_over(now_s)
                    return
            self._goto(Phase.SET_GUIDED, now_s, "EKF on GPS, home known, receiver present")
            self.link.set_mode(GUIDED)
        elif now_s - self.phase_since_s > HEALTHY_TIMEOUT_S:
            # A search without a working transceiver would only pretend to search.
            self._error(now_s, f"not taking off: no {', no '.join(missing)}")
        elif origin is None and now_s - self.home_asked_s >= HOME_RETRY_S:
            # Timed from the last request, so that a jump of the vehicle's clock (a link that
            # was silent) asks once, not once a tick until a count catches up.
            self.home_asked_s = now_s
            self.link.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)

    def _restarted_since_saved(self) -> str | None:
        """Why a resumed search must not go on with this vehicle: its clock is behind the
        saved search's (a vehicle restarted since, as a battery swap restarts it, or another
        one), so that the saved times and the new ones would be two clocks in one report."""
        r = self.resume
        if r is None:
            return None
        booted = self.link.telemetry.boot_unix_s
        if (
            booted is not None
            and r.vehicle_boot_unix_s is not None
            and abs(booted - r.vehicle_boot_unix_s) > BOOT_SLACK_S
        ):
            return (
                f"not resuming: the vehicle booted {booted - r.vehicle_boot_unix_s:.0f} s after "
                f"the one the saved search flew: it has been restarted since; {_ONE_FLIGHT}"
            )
        times = [v.time_found_s for v in r.victims]
        if r.mission_start_s is not None:
            times.append(r.mission_start_s)
        saved = max(times, default=None)
        now = self.link.telemetry.time_s
        if saved is None or now >= saved:
            return None
        return (
            f"not resuming: the vehicle's clock ({now:.0f} s) is behind the saved search's "
            f"({saved:.0f} s): it has been restarted since; {_ONE_FLIGHT}"
        )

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
                self._error(now_s, self._refusal(what, result))
                return False
            if now_s - self.link.pending[command].sent_s > 1.0:
                retry()  # refused for now (pre-arm checks settling): try again each second
        return False

    def _refusal(self, what: str, result: int) -> str:
        """Why a command failed: unanswered, or refused with the vehicle's last words."""
        if result == NOT_ANSWERED:
            return (
                f"{what} not answered ({COMMAND_ATTEMPTS} attempts, no COMMAND_ACK)"
                f"{self.link.signing_hint()}"
            )
        return f"{what} refused: {self._last_statustext() or f'result {result}'}"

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
            self._forget_earlier_marks()

    def _tick_takeoff(self, now_s: float, readings: list[ArvaReading]) -> None:
        tm = self.link.telemetry
        if tm.pos_ned_m is None or tm.home_ned_m is None:
            # Checked before arming; a vehicle that stops saying where it is does not climb
            # unwatched forever.
            if now_s - self.phase_since_s > TAKEOFF_TIMEOUT_S:
                what = "position (LOCAL_POSITION_NED)" if tm.pos_ned_m is None else "home position"
                self._error(now_s, f"take-off not seen: no {what}")
            return
        alt = tm.home_ned_m[2] - tm.pos_ned_m[2]
        result = self.link.command_result(mavlink.MAV_CMD_NAV_TAKEOFF)
        if result is not None and result != mavlink.MAV_RESULT_ACCEPTED and not self._rising(alt):
            # Believe the vehicle: a retry whose first copy got through (its answer lost on
            # the link) is refused ("already flying") by a vehicle on its way up. A refused
            # retry is final only once the vehicle has had time to show it is not climbing.
            retried = self.link.pending[mavlink.MAV_CMD_NAV_TAKEOFF].attempts > 1
            if not retried or now_s - self.phase_since_s > TAKEOFF_EVIDENCE_S:
                self._error(now_s, self._refusal("take-off", result))
                return
        if (
            abs(alt - self.config.takeoff_alt_m) <= TAKEOFF_TOLERANCE_M
            and abs(tm.vel_ned_m_s[2]) < 0.3
        ):
            self._plan(now_s)
        elif now_s - self.phase_since_s > TAKEOFF_TIMEOUT_S:
            self._error(now_s, f"take-off did not reach {self.config.takeoff_alt_m} m")

    def _rising(self, alt_m: float) -> bool:
        """Whether the vehicle shows it is taking off (its land detector, height, climb)."""
        tm = self.link.telemetry
        return (
            tm.landed_state in (mavlink.MAV_LANDED_STATE_TAKEOFF, mavlink.MAV_LANDED_STATE_IN_AIR)
            or alt_m > TAKEOFF_RISING_M
            or tm.vel_ned_m_s[2] < -TAKEOFF_RISING_M_S
        )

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
        self._forget_earlier_marks()
        self._plan(now_s, took_over=True)

    def _forget_earlier_marks(self) -> None:
        """A new search (not a resumed one, whose marks are its own) unmarks every channel on
        the receiver: what an earlier search marked (the receiver stays powered between
        flights, or another companion flew it) must be heard again."""
        if self.resume is None:
            self.link.command(
                mavlink.MAV_CMD_USER_1, 0, 1, component=mavlink.MAV_COMP_ID_PERIPHERAL
            )

    def _restore(self, now_s: float) -> None:
        """A resumed search takes over its saved state in the air: its start (which arming
        moved), and the victims found before (the mission's since it began), marked again on
        the receiver."""
        r = self.resume
        if r is None:
            return
        self._restored = True
        self.mission_start_s = r.mission_start_s if r.mission_start_s is not None else now_s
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
        self.plan = Plan(pattern, trajectory, self._generator(start, trajectory))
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
