"""Close in: the fine search that brackets the strongest reading at constant height, then
mark the channel on the receiver and locate the victim (a background fit), announced.
"""

import functools
import logging
import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from avalanche import geodetic_from_ned
from companion.localise import VictimEstimate, fit_dipole, locate
from companion.mission.base import MissionBase
from companion.mission.model import (
    FLOOR_GAIN_PER_S,
    MARK_TIMEOUT_S,
    MAX_FINE_SEARCH_S,
    WAYPOINT_REACHED_M,
    Approach,
    Phase,
)
from companion.outcome import Outcome
from companion.vehicle import ArvaReading
from companion.victim import FoundVictim

log = logging.getLogger("companion.mission")


class LocatePhases(MissionBase):
    """See the module doc."""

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
            self.background.submit("centre", now_s, functools.partial(fit_dipole, readings))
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
        vd = self._floor_limited(FLOOR_GAIN_PER_S * (a.fine_height_d - d), vn, ve)
        self._send(self._need_plan().gen.track_velocity((vn, ve, vd)))

    def _locate(self, now_s: float) -> None:
        """Found: mark the channel on the receiver now, estimate in the background."""
        a = self._need_approach()
        tm = self.link.telemetry
        readings = list(self.record.readings.get(a.channel, []))
        job = functools.partial(locate, readings, tm.gps_h_acc_m, self.config.height_sigma_m)
        self.background.submit("locate", now_s, job)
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
