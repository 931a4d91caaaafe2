"""The search pattern: the transit to it, following it, watching for a signal (in approach
range, or a tracked one being passed by), and rejoining it where it was left.
"""

import logging

from companion.mission.base import MissionBase
from companion.mission.model import (
    PASSING_MARGIN_M,
    PASSING_SHARE,
    Approach,
    Contact,
    Phase,
)
from companion.vehicle import ArvaReading

log = logging.getLogger("companion.mission")


class SearchPhases(MissionBase):
    """See the module doc."""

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
            if now_s - c.last.time_s <= hold and c.approachable() and now_s >= c.retry_after_s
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
