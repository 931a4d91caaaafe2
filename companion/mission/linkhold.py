"""Riding out a link outage: hold while the vehicle is not heard, take up the flight again
from where the vehicle reports itself when it is, give up when it stays silent.

While no position has come from the vehicle for :data:`LINK_STALE_S` (vehicle time), the
mission cannot supervise what it cannot see: the tracking and receiver checks would only
measure the outage. It brakes its setpoints to a hover (what ArduCopter itself does once
GUID_TIMEOUT passes without one) and waits. When positions come again (or ticks resume after
as long a gap, as in a paced flight whose clock is the vehicle's messages), the vehicle is
where GUID_TIMEOUT left it, not where the setpoints were: the setpoint generator restarts from
the reported state, the supervision restarts its clocks, and a search under way rejoins the
pattern where it was left (the track flown unheard is not counted as listened, so coverage
shows the gap and the holes can fill it). After :data:`LINK_LOST_S` without a position the
link is lost: LINK_LOST, RTL commanded in case the uplink still works, ABORTED_LINK.
"""

import dataclasses
import logging
import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.mission.base import MissionBase
from companion.mission.model import LINK_LOST_S, LINK_STALE_S, Phase
from companion.outcome import Fault, Outcome
from companion.trajectory import State
from companion.vehicle import RTL

log = logging.getLogger("companion.mission")


class LinkHold(MissionBase):
    """See the module doc."""

    def _link_out(self, now_s: float) -> bool:
        """Whether this tick is spent holding for the link (True) or flown as usual."""
        tm = self.link.telemetry
        fresh = now_s - tm.position_time_s <= LINK_STALE_S
        if fresh:
            if now_s - self._heard_tick_s > LINK_STALE_S and math.isfinite(self._heard_tick_s):
                self._link_back(now_s, now_s - self._heard_position_s)
            self._heard_tick_s = now_s
            self._heard_position_s = tm.position_time_s
            return False
        if self.link_out_since_s is None:
            self.link_out_since_s = now_s
            self._link_gone(now_s, now_s - tm.position_time_s)
        if now_s - tm.position_time_s > LINK_LOST_S:
            self.fail(
                Outcome.ABORTED_LINK,
                now_s,
                f"no position from the vehicle for {LINK_LOST_S:g} s",
                Fault.LINK_LOST,
                RTL,
            )
            return True
        if self.plan is not None:
            self._hold()
        return True

    def _link_gone(self, now_s: float, silent_s: float) -> None:
        log.warning("%7.2f s  link: no position for %.1f s, holding", now_s, silent_s)
        self.record.link_outages.append((now_s - silent_s, math.nan))
        plan = self.plan
        if self.phase is Phase.SEARCH and plan is not None:
            # Rejoin where the vehicle was last heard, not where the unheard setpoints got to.
            self.leave_tau_s = max(plan.gen.path_time_s - silent_s, 0.0)

    def _link_back(self, now_s: float, silent_s: float) -> None:
        """The vehicle is heard again after ``silent_s``: fly on from where it is."""
        log.warning("%7.2f s  link: back after %.1f s", now_s, silent_s)
        self.link.statustext(f"link back after {silent_s:.0f} s", mavlink.MAV_SEVERITY_WARNING)
        outages = self.record.link_outages
        held = self.link_out_since_s is not None
        if held:
            outages[-1] = (outages[-1][0], now_s)
        else:  # ticks skipped (a paced flight's clock stops with the link): no hold was flown
            outages.append((now_s - silent_s, now_s))
            if self.phase is Phase.SEARCH and self.plan is not None:
                self.leave_tau_s = self.plan.gen.path_time_s
        self.link_out_since_s = None
        self.supervisor.restart(now_s)
        self._pause_clocks(now_s, silent_s)
        plan = self.plan
        if plan is None:
            return
        tm = self.link.telemetry
        start = State(self._position(), tm.vel_ned_m_s, (0.0, 0.0, 0.0))
        self.plan = dataclasses.replace(plan, gen=self._generator(start, plan.trajectory))
        self.last_sent = None
        if self.phase is Phase.SEARCH:
            self._start_rejoin(now_s, f"link back after {silent_s:.0f} s")

    def _pause_clocks(self, now_s: float, silent_s: float) -> None:
        """The phase's timeouts and the approach's signal hold count time the vehicle was
        heard: an outage is not a transmitter gone quiet nor an approach taking too long."""
        self.phase_since_s = min(self.phase_since_s + silent_s, now_s)
        a = self.approach
        if a is not None:
            a.started_s = min(a.started_s + silent_s, now_s)
            a.last_reading_s = min(a.last_reading_s + silent_s, now_s)
            a.fine_started_s = min(a.fine_started_s + silent_s, now_s)
