"""The end: the coverage of the reported track, the holes flown, the return home, the
landing, and the wait for a vehicle flying its safe action after a fault.
"""

import logging
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.flown import Coverage
from companion.mission.base import MissionBase
from companion.mission.model import (
    ABORT_WAIT_S,
    HOLE_PASS_EXTENSION_M,
    HOLES_MIN_BATTERY_PCT,
    Phase,
)
from companion.outcome import Fault, Outcome
from companion.supervise import crash_text
from companion.trajectory import State
from companion.vehicle import GUIDED, LAND, ArvaReading

log = logging.getLogger("companion.mission")


class EndingPhases(MissionBase):
    """See the module doc."""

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
        revisits = self._revisit_passes()
        if (
            (holes or revisits)
            and self.hole_passes is None
            and (battery < 0 or battery >= HOLES_MIN_BATTERY_PCT)
        ):
            self.hole_passes = revisits + self._plan_hole_passes(cov)
            why = (
                f"{len(holes)} holes left, {len(revisits) // 2} transmitters to try again, "
                f"{len(self.hole_passes) // 2} passes"
            )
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

    def _revisit_passes(self) -> list[tuple[float, float]]:
        """A pass through where each transmitter heard but not found was last heard (an
        approach abandoned, tried again), along the pattern's lines."""
        plan = self._need_plan()
        u = (math.cos(plan.pattern.line_yaw_rad), math.sin(plan.pattern.line_yaw_rad))
        points: list[tuple[float, float]] = []
        for c in sorted(self.contacts.values(), key=lambda c: c.channel):
            if c.channel in self.found_channels or not c.approachable():
                continue
            n, e, _ = c.last.pos_ned_m
            half = HOLE_PASS_EXTENSION_M
            points += [(n - half * u[0], e - half * u[1]), (n + half * u[0], e + half * u[1])]
        return points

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
        crash = crash_text(tm, now_s) if not tm.armed else None
        if crash is not None:
            why = f"the vehicle crashed landing ({crash})"
            self.fail(Outcome.ABORTED_FAILSAFE, now_s, why, Fault.VEHICLE_CRASHED, None)
        elif not tm.armed and tm.landed_state in (0, mavlink.MAV_LANDED_STATE_ON_GROUND):
            self.mission_end_s = now_s
            self._goto(Phase.DONE, now_s, "landed and disarmed")

    def _tick_done(self, now_s: float, readings: list[ArvaReading]) -> None:
        return

    def _tick_aborted(self, now_s: float, readings: list[ArvaReading]) -> None:
        """The vehicle flies its safe action; wait (bounded) until it has disarmed."""
        tm = self.link.telemetry
        if not tm.armed:
            crash = crash_text(tm, now_s)
            if crash is not None and self.fault is not Fault.VEHICLE_CRASHED:
                # The cause stays the fault; the team must know how it ended, too.
                self.error = f"{self.error}; then the vehicle crashed ({crash})"
            self.mission_end_s = now_s
            self._goto(Phase.DONE, now_s, "vehicle disarmed after the abort")
        elif now_s - self.phase_since_s > ABORT_WAIT_S:
            # The companion stops here; the vehicle does not: whoever has it must know.
            still = f"the vehicle is still armed after {ABORT_WAIT_S:g} s (mode {tm.custom_mode})"
            self.error = f"{self.error}; {still}" if self.error else still
            self._goto(Phase.DONE, now_s, f"vehicle still armed after {ABORT_WAIT_S:g} s")
