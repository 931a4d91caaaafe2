"""The state machine itself: one tick per control period, the supervision in flight, the
progress display, and the dispatch to the phase being flown.
"""

import logging

from companion.flown import LISTEN_S
from companion.mission.approach import ApproachPhases
from companion.mission.ending import EndingPhases
from companion.mission.linkhold import LinkHold
from companion.mission.locate import LocatePhases
from companion.mission.model import (
    FLYING_PHASES,
    GROUND_PHASES,
    PROGRESS_PERIOD_S,
    Phase,
)
from companion.mission.search import SearchPhases
from companion.mission.startup import StartupPhases
from companion.supervise import Departure
from companion.vehicle import GUIDED, ArvaReading

log = logging.getLogger("companion.mission")


class Mission(StartupPhases, SearchPhases, ApproachPhases, LocatePhases, EndingPhases, LinkHold):
    """The companion's mission logic, driven by ``tick(now_s)`` at the control rate."""

    @property
    def coverage_progress(self) -> float:
        """The report's coverage of the track flown so far (for the progress display),
        measured every :data:`PROGRESS_PERIOD_S` in the background while
        ``measure_progress`` (a display shows it: on a mission of the default avalanche the
        measurements cost as much CPU as all its dipole fits)."""
        if self.final_coverage is not None:
            return self.final_coverage
        if self.coverage is not None:
            return self.coverage.fraction
        return self._coverage_so_far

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
        if tm.pos_ned_m is not None and tm.armed and self.phase not in GROUND_PHASES:
            self.record.track.append((now_s, *tm.pos_ned_m))
            last = self.supervisor.last_reading_s
            self.record.listening.append(last is not None and now_s - last <= LISTEN_S)
        self._progress(now_s)
        if self.phase in FLYING_PHASES and self._link_out(now_s):
            return
        if self.phase in FLYING_PHASES or self.phase is Phase.TAKEOFF:
            departure = self._supervise(now_s)
            if departure is not None:
                self._depart(now_s, departure)
                return
        self._handle(now_s, new_readings)
        if self.phase in FLYING_PHASES and self._sent_s != now_s:
            # A phase that ended without a setpoint hands the tick to the next one: in flight,
            # no control period goes without its setpoint.
            self._handle(now_s, [])

    def _handle(self, now_s: float, readings: list[ArvaReading]) -> None:
        getattr(self, f"_tick_{self.phase.name.lower()}")(now_s, readings)

    def _progress(self, now_s: float) -> None:
        """Keep the displayed coverage the report's: measured in the background now and then."""
        ready, fraction = self.background.take("progress", now_s, wait=False)  # display only
        if ready:
            self._coverage_so_far = fraction
        if not self.measure_progress:
            return
        if self.phase in FLYING_PHASES and now_s - self._progress_s >= PROGRESS_PERIOD_S:
            self._progress_s = now_s
            self._submit_coverage("progress", now_s, fraction_only=True)

    def _supervise(self, now_s: float) -> Departure | None:
        tm = self.link.telemetry
        if self.phase is Phase.TAKEOFF:
            # On its way up: armed and in GUIDED; the ground and the setpoints come later.
            if tm.armed and tm.custom_mode == GUIDED:
                return None
            return self.supervisor.check(now_s, tm, GUIDED, None, None)
        pos = tm.pos_ned_m
        ground = self._terrain_down(pos[0], pos[1]) if pos is not None else None
        homeward = self.phase is Phase.RETURN
        return self.supervisor.check(now_s, tm, GUIDED, self.last_sent, ground, homeward)
