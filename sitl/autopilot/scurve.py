"""AC_WPNav's S-curve legs: how ArduCopter 4.6 flies from one waypoint to the next.

ArduCopter does not shape a waypoint target as it shapes a GUIDED one (PSC_JERK_XY, toward
wherever the target is). It plans each straight leg once, rest to rest, as a jerk-limited
S-curve (AP_Math/SCurve): the speed rises and falls in jerk pulses whose own rise and fall
are raised cosines, so that the snap is bounded too. The limits (AC_WPNav
``calc_scurve_jerk_and_snap`` and ``wp_and_spline_init``):

- jerk: WPNAV_JERK (1 m/s³; the lean-rate limit ATC_ANG_*_MAX·g is off by default);
- snap: jerk·π / (2·ATC_INPUT_TC), halved: 5.2 m/s⁴ with ATC_INPUT_TC's 0.15 s, so each
  jerk pulse takes ``tj`` = jerk·π / (2·snap) = 0.3 s to rise and to fall;
- acceleration and speed along the leg: WPNAV_ACCEL and WPNAV_SPEED horizontally,
  WPNAV_ACCEL_Z and WPNAV_SPEED_UP / _DN vertically, whichever binds first in the leg's
  direction (``kinematic_limit``).

A waypoint the vehicle flies through (a "fast" waypoint: no hold, and the next item is a
waypoint) is not stopped at: the next leg starts while this one decelerates, and the target is
the sum of both legs' displacements, which rounds the corner (SCurve
``advance_target_along_track``). The corner is taken only where its apex stays within
WPNAV_RADIUS of the waypoint, no faster than either leg's speed and within the corner
acceleration; the waypoint counts as reached at the apex (halfway through the overlap). A
leg's clock slows when the vehicle lags its target (AC_WPNav's ``track_scalar_dt``), so that
the target does not run away from a vehicle held back by wind.

The position controller is given the S-curve's position, velocity and acceleration as they
are (AC_PosControl ``set_pos_vel_accel``): it is already smooth.
"""

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from enum import Enum

Vec = tuple[float, float, float]

SNAP_MARGIN = 0.5
"""AC_WPNav halves the snap the attitude controller could follow."""
TRACK_SCALER_MARGIN = 0.05
"""AC_WPNav's 5 % allowance above the speed the vehicle achieves, in ``track_scalar_dt``."""


class Jerk(Enum):
    CONSTANT = "constant"
    RISE = "rise"
    """Raised cosine from 0 to the segment's jerk."""
    FALL = "fall"
    """Raised cosine from the segment's jerk to 0."""


@dataclass(frozen=True)
class Segment:
    kind: Jerk
    jerk: float
    duration_s: float
    t0: float
    a0: float
    v0: float
    s0: float

    def at(self, tau: float) -> tuple[float, float, float]:
        """Distance, speed and acceleration ``tau`` seconds into the segment."""
        j, a0, v0, s0 = self.jerk, self.a0, self.v0, self.s0
        base_s = s0 + v0 * tau + 0.5 * a0 * tau * tau
        base_v = v0 + a0 * tau
        if self.kind is Jerk.CONSTANT or self.duration_s <= 0.0:
            return (base_s + j * tau**3 / 6.0, base_v + 0.5 * j * tau * tau, a0 + j * tau)
        w = self.duration_s / math.pi
        sign = -1.0 if self.kind is Jerk.RISE else 1.0
        sn, cs = math.sin(tau / w), math.cos(tau / w)
        h = 0.5 * j
        a = a0 + h * (tau + sign * w * sn)
        v = base_v + h * (0.5 * tau * tau + sign * w * w * (1.0 - cs))
        s = base_s + h * (tau**3 / 6.0 + sign * (w * w * tau - w**3 * sn))
        return s, v, a

    def end(self) -> tuple[float, float, float]:
        return self.at(self.duration_s)


@dataclass(frozen=True)
class _Phase:
    """One speed change from rest to ``v`` (or back): a jerk pulse, constant acceleration
    ``t4``, the opposite pulse; each pulse rises for ``tj``, holds ``jm`` for ``t2``, falls."""

    jm: float
    tj: float
    t2: float
    t4: float

    @property
    def duration_s(self) -> float:
        return 2.0 * (2.0 * self.tj + self.t2) + self.t4


def _phase(v: float, accel: float, jerk: float, tj: float) -> _Phase:
    """The quickest speed change from rest to ``v`` within ``accel`` and ``jerk``."""
    t2_full = max(0.0, accel / jerk - tj)
    peak = jerk * (tj + t2_full)  # the acceleration a whole pulse reaches
    if peak * (2.0 * tj + t2_full) <= v:  # the acceleration limit is reached: hold it
        return _Phase(jerk, tj, t2_full, v / peak - (2.0 * tj + t2_full))
    if v <= 2.0 * jerk * tj * tj:  # a tiny change: shorter raised cosines of lower jerk
        return _Phase(v / (2.0 * tj * tj), tj, 0.0, 0.0)
    # v = a·(tj + a/jerk) for the pulse's peak a: no constant acceleration
    a = 0.5 * jerk * (-tj + math.sqrt(tj * tj + 4.0 * v / jerk))
    return _Phase(jerk, tj, max(0.0, a / jerk - tj), 0.0)


def _pulse(sign: float, p: _Phase) -> list[tuple[Jerk, float, float]]:
    jm = sign * p.jm
    return [(Jerk.RISE, jm, p.tj), (Jerk.CONSTANT, jm, p.t2), (Jerk.FALL, jm, p.tj)]


@dataclass(frozen=True)
class Profile:
    """A rest-to-rest S-curve over ``length_m`` (1-D)."""

    length_m: float
    segments: tuple[Segment, ...]
    speed_m_s: float
    """The top speed it reaches."""
    turn_in_s: float
    """When its acceleration starts to fall (SCurve ``time_turn_in``)."""
    turn_out_s: float
    """When its deceleration begins (SCurve ``time_turn_out``)."""
    _starts: tuple[float, ...] = field(repr=False, default=())

    @property
    def duration_s(self) -> float:
        last = self.segments[-1]
        return last.t0 + last.duration_s

    def at(self, t: float) -> tuple[float, float, float]:
        """Distance, speed and acceleration at ``t`` (before: at rest at 0; after: at the end)."""
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= self.duration_s:
            return self.length_m, 0.0, 0.0
        seg = self.segments[max(0, bisect_right(self._starts, t) - 1)]
        s, v, a = seg.at(t - seg.t0)
        return min(max(s, 0.0), self.length_m), max(v, 0.0), a


def profile(length_m: float, speed: float, accel: float, jerk: float, snap: float) -> Profile:
    """The quickest rest-to-rest S-curve over ``length_m`` within the limits (SI units)."""
    tj = jerk * math.pi / (2.0 * snap)
    if length_m <= 0.0:
        return _build(0.0, _Phase(0.0, 0.0, 0.0, 0.0), 0.0, 0.0)

    def distance(v: float) -> float:  # accelerating to v and back to rest
        return v * _phase(v, accel, jerk, tj).duration_s

    if distance(speed) <= length_m:
        top = speed
    else:  # too short to reach the speed: the top speed that fits
        lo, hi = 0.0, speed
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if distance(mid) <= length_m else (lo, mid)
        top = lo
    phase = _phase(top, accel, jerk, tj)
    cruise = (length_m - distance(top)) / top if top > 0.0 else 0.0
    return _build(length_m, phase, top, max(0.0, cruise))


def _build(length_m: float, p: _Phase, top: float, cruise_s: float) -> Profile:
    pieces = [
        *_pulse(1.0, p),
        (Jerk.CONSTANT, 0.0, p.t4),
        *_pulse(-1.0, p),
        (Jerk.CONSTANT, 0.0, cruise_s),
        *_pulse(-1.0, p),
        (Jerk.CONSTANT, 0.0, p.t4),
        *_pulse(1.0, p),
    ]
    segments = []
    t, s, v, a = 0.0, 0.0, 0.0, 0.0
    for kind, jm, dur in pieces:
        seg = Segment(kind, jm, dur, t, a, v, s)
        segments.append(seg)
        s, v, a = seg.end()
        t += dur
    accel_s = p.duration_s
    return Profile(
        length_m=length_m,
        segments=tuple(segments),
        speed_m_s=top,
        turn_in_s=2.0 * p.tj + p.t2 + p.t4,
        turn_out_s=accel_s + cruise_s,
        _starts=tuple(seg.t0 for seg in segments),
    )


@dataclass(frozen=True)
class NavLimits:
    """What AC_WPNav plans its legs within (SI)."""

    speed_xy_m_s: float
    speed_up_m_s: float
    speed_down_m_s: float
    accel_xy_m_s2: float
    accel_z_m_s2: float
    jerk_m_s3: float
    radius_m: float
    """WPNAV_RADIUS: how close the corner's apex (or a stop) must come to the waypoint."""
    input_tc_s: float = 0.15
    """ATC_INPUT_TC (ArduCopter's default 0.15 s): the attitude input's time constant, which
    sets the snap (floored at 0.1 s, as AC_WPNav does)."""

    @property
    def snap_m_s4(self) -> float:
        return SNAP_MARGIN * self.jerk_m_s3 * math.pi / (2.0 * max(self.input_tc_s, 0.1))

    @property
    def corner_accel_m_s2(self) -> float:
        """WPNAV_ACCEL_C's default: twice WPNAV_ACCEL."""
        return 2.0 * self.accel_xy_m_s2


def kinematic_limit(unit: Vec, max_xy: float, max_up: float, max_down: float) -> float:
    """The largest speed (or acceleration) along ``unit`` (NED) within a horizontal limit and
    separate limits up and down (ArduPilot's ``kinematic_limit``)."""
    xy = math.hypot(unit[0], unit[1])
    down = unit[2]
    vertical = max_down if down > 0.0 else max_up
    if xy < 1e-9:
        return vertical
    if abs(down) < 1e-9:
        return max_xy
    return min(max_xy / xy, vertical / abs(down))


@dataclass(frozen=True)
class Leg:
    """A straight leg and its S-curve."""

    origin: Vec
    destination: Vec
    unit: Vec
    curve: Profile

    @classmethod
    def between(cls, origin: Vec, destination: Vec, lim: NavLimits) -> "Leg":
        d = tuple(b - a for a, b in zip(origin, destination, strict=True))
        length = math.hypot(*d)
        unit: Vec = (d[0] / length, d[1] / length, d[2] / length) if length > 0 else (0.0, 0.0, 0.0)
        speed = kinematic_limit(unit, lim.speed_xy_m_s, lim.speed_up_m_s, lim.speed_down_m_s)
        accel = kinematic_limit(unit, lim.accel_xy_m_s2, lim.accel_z_m_s2, lim.accel_z_m_s2)
        curve = profile(length, speed, accel, lim.jerk_m_s3, lim.snap_m_s4)
        return cls(origin, destination, unit, curve)

    def offset(self, t: float) -> tuple[Vec, Vec, Vec]:
        """Displacement from the origin, velocity and acceleration at ``t``."""
        s, v, a = self.curve.at(t)
        u = self.unit
        return (
            (u[0] * s, u[1] * s, u[2] * s),
            (u[0] * v, u[1] * v, u[2] * v),
            (u[0] * a, u[1] * a, u[2] * a),
        )


def _add(a: Vec, b: Vec) -> Vec:
    return a[0] + b[0], a[1] + b[1], a[2] + b[2]


def _sub(a: Vec, b: Vec) -> Vec:
    return a[0] - b[0], a[1] - b[1], a[2] - b[2]


class WaypointNav:
    """AC_WPNav's waypoint controller: this leg, the one before (still finishing its corner)
    and the one after (once its corner has begun)."""

    def __init__(self, lim: NavLimits, start: Vec) -> None:
        self.lim = lim
        self.destination = start
        self.this: Leg | None = None
        self.prev: Leg | None = None
        self.next: Leg | None = None
        self.t_this = self.t_prev = self.t_next = 0.0
        self.next_started = False
        self.fast = False
        self.reached = True
        self.time_scale = 1.0
        self.target: tuple[Vec, Vec, Vec] = (start, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    def set_destination(self, destination: Vec, lim: NavLimits) -> None:
        """Fly to ``destination`` from the last one (``set_wp_destination``)."""
        self.lim = lim
        self.prev, self.t_prev = self.this, self.t_this
        if self.fast and self.next is not None:
            self.this, self.t_this = self.next, self.t_next  # (perhaps) already in the corner
        else:
            self.this, self.t_this = Leg.between(self.destination, destination, lim), 0.0
        self.next, self.t_next, self.next_started = None, 0.0, False
        self.destination = destination
        self.fast = False
        self.reached = False

    def set_next(self, destination: Vec) -> None:
        """The waypoint after this one: fly through this one (``set_wp_destination_next``)."""
        self.next, self.t_next = Leg.between(self.destination, destination, self.lim), 0.0
        self.next_started = False
        self.fast = True

    def advance(self, dt_s: float, pos: Vec, vel: Vec, pos_p: float) -> tuple[Vec, Vec, Vec]:
        """One step: the target position, velocity and acceleration (NED)."""
        this = self.this
        if this is None:
            return self.target
        dt = self._scaled(dt_s, pos, vel, pos_p)
        self.t_this = min(self.t_this + dt, this.curve.duration_s)
        off, v, a = this.offset(self.t_this)
        p = _add(this.origin, off)
        if self.prev is not None:  # what is left of the corner before this leg
            self.t_prev = min(self.t_prev + dt, self.prev.curve.duration_s)
            pp, pv, pa = self.prev.offset(self.t_prev)
            p = _add(p, _sub(pp, _sub(self.prev.destination, self.prev.origin)))
            v, a = _add(v, pv), _add(a, pa)
        finished = self.t_this >= this.curve.duration_s
        nxt = self.next
        if nxt is not None and (self.next_started or self._corner_begins(this)):
            self.next_started = True
            self.t_next = min(self.t_next + dt, nxt.curve.duration_s)
            np_, nv, na = nxt.offset(self.t_next)
            p, v, a = _add(p, np_), _add(v, nv), _add(a, na)
            finished |= self.t_next >= this.curve.duration_s - self.t_this
        if finished and not self.reached:
            self.reached = self.fast or math.dist(pos, self.destination) <= self.lim.radius_m
        self.target = (p, v, a)
        return self.target

    def _corner_begins(self, this: Leg) -> bool:
        """Whether the next leg starts now: late enough that the corner's apex (halfway
        through the overlap) stays within WPNAV_RADIUS, under both legs' speeds and within the
        corner acceleration (SCurve ``advance_target_along_track``)."""
        nxt = self.next
        assert nxt is not None
        c, t = this.curve, self.t_this
        if not self.fast or t < c.turn_out_s - nxt.curve.turn_in_s:
            return False
        if c.at(t)[0] < 0.5 * c.length_m:
            return False
        left = c.duration_s - t
        if left >= 0.5 * nxt.curve.duration_s:
            return False
        p1, v1, a1 = this.offset(t + 0.5 * left)
        p2, v2, a2 = nxt.offset(0.5 * left)
        apex = _add(_sub(p1, _sub(this.destination, this.origin)), p2)
        speed = math.hypot(v1[0] + v2[0], v1[1] + v2[1])
        accel = math.hypot(a1[0] + a2[0], a1[1] + a2[1])
        return (
            math.hypot(*apex) < self.lim.radius_m
            and speed < min(c.speed_m_s, nxt.curve.speed_m_s)
            and accel < self.lim.corner_accel_m_s2
        )

    def _scaled(self, dt_s: float, pos: Vec, vel: Vec, pos_p: float) -> float:
        """The leg's clock: slowed while the vehicle lags the target (``track_scalar_dt``,
        filtered with the time constant WPNAV_ACCEL / WPNAV_JERK)."""
        tp, tv, _ = self.target
        speed = math.hypot(*tv)
        scale = 1.0
        if speed > 1e-6:
            u = (tv[0] / speed, tv[1] / speed, tv[2] / speed)
            err = sum((t - q) * k for t, q, k in zip(tp, pos, u, strict=True))
            along = sum(q * k for q, k in zip(vel, u, strict=True))
            scale = min(max(TRACK_SCALER_MARGIN + (along - pos_p * err) / speed, 0.0), 1.0)
        tc = self.lim.accel_xy_m_s2 / self.lim.jerk_m_s3
        self.time_scale += (scale - self.time_scale) * min(1.0, dt_s / tc)
        return self.time_scale * dt_s
