"""The approach to a heard transmitter: flux following (seed eq. 8-10), the flux sign from a
background dipole fit, flying by the fit where the flux cannot lead, abandoning a lost one.
"""

import functools
import logging
import math

from companion.localise import VictimEstimate, fit_dipole, full_field_distance
from companion.mission.base import MissionBase
from companion.mission.model import (
    BY_FIT_MAX_UNCERTAINTY_M,
    BY_FIT_SILENCE_S,
    COARSE_FIT_READINGS,
    COARSE_FIT_WINDOW,
    FINE_RANGE_M,
    MAX_APPROACH_S,
    RETRY_AFTER_S,
    STALL_MAX_DISTANCE_M,
    STALL_PROGRESS_M,
    STALL_READINGS,
    Approach,
    Vec3,
)
from companion.vehicle import ArvaReading

log = logging.getLogger("companion.mission")


class ApproachPhases(MissionBase):
    """See the module doc."""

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
                functools.partial(
                    fit_dipole,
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
                self._tried(a)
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
        vd = self._floor_limited(vd, vn, ve)
        self._send(self._need_plan().gen.track_velocity((vn, ve, vd)))

    @staticmethod
    def _usable_guess(a: Approach) -> VictimEstimate | None:
        """The approach's dipole fit, if it locates the transmitter well enough to fly to."""
        g = a.guess
        good = (
            g is not None
            and g.method == "dipole-fit"
            and g.sigma_radius_m <= BY_FIT_MAX_UNCERTAINTY_M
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

    def _tried(self, a: Approach) -> None:
        """An approach that ends without its transmitter found: how close it came."""
        c = self.contacts.get(a.channel)
        if c is not None:
            c.tried_m = min(c.tried_m, a.best_m)

    def _abandon(self, now_s: float, why: str) -> None:
        a = self._need_approach()
        self._tried(a)
        c = self.contacts.get(a.channel)
        if c is not None:
            # Tried again later (when heard again, from elsewhere), not at once.
            c.retry_after_s = now_s + RETRY_AFTER_S
        self.approach = None
        self._start_rejoin(now_s, why)
