"""Trajectory: TOPPRA times the search pattern; Ruckig streams jerk-limited setpoints.

Two stages (DESIGN §2, STYLE convention 11):

1. :func:`plan_trajectory` hands the pattern's exact geometry (lines and arcs,
   :class:`~companion.coverage.PatternPath`) to TOPPRA, which finds the fastest rest-to-rest
   timing along it under velocity and acceleration limits, in milliseconds. The result,
   :class:`PathTrajectory`, is a pure function of time (``state_at(t_s)``), sampled on the
   companion's tick clock.
2. :class:`SetpointGenerator` turns one of three wishes into one new commanded
   :class:`State` (position, velocity, acceleration) per control tick, with Ruckig: follow
   the TOPPRA trajectory, go to a target state (position interface), or track a wanted
   velocity (velocity interface). Every tick starts from the last commanded state, so that
   switching between them at any tick is continuous in position, velocity and acceleration.
   Ruckig runs with a fixed ``delta_time`` (the setpoint period), every ``Result`` is checked,
   and only target states are used: never Ruckig's intermediate waypoints (the community
   build sends them to a remote service).

Limits. ArduPilot limits the horizontal *norm* of speed, acceleration and jerk and the
vertical apart (climb and descent speed, vertical acceleration and jerk); TOPPRA's and
Ruckig's limits are per axis. The scheme, provable:

- Both run in a horizontal frame ``F`` yawed by ``frame_yaw_rad`` = the direction of the
  pattern's lines − 45°, with per-axis horizontal limits ``L/√2`` (``L`` each of speed,
  acceleration, jerk). A horizontal vector inside the box ``|x|, |y| <= L/√2`` has a norm
  ``<= L``, and rotating back to NED keeps norms: *every* state Ruckig emits meets the norm
  limits, whatever it was asked to do. The vertical axis has its own limits (down positive:
  velocity in ``[-climb, descent]``).
- The lines run along the frame's diagonal, where the box reaches the full ``L``, and so does
  their perpendicular (the joins of a rectangular area). Only other directions (the turns, the
  joins of a sheared area, the leg home) are slower, down to ``L/√2`` along an axis of ``F``.
- Jerk is measured as the difference of consecutive accelerations over the period. Ruckig's
  trajectories have continuous acceleration and piecewise-constant jerk ``|j| <= J/√2`` per
  axis, and every new motion starts from the last commanded acceleration, so the difference is
  at most ``J/√2`` per axis (norm ``<= J``) across switches too; vertically
  ``<= vertical_jerk``.
- Ruckig stays inside its limits when it starts from a state from which they can be kept
  (``v + a²/2j <= v_max`` while ``a > 0``, mirrored below). Every emitted state lies on such a
  trajectory, so every next motion starts from one. Targets are clipped into the same set
  (:func:`_clip_target_axis`); a wanted velocity beyond the box is scaled down into it, its
  direction kept.

Tracking. TOPPRA's timing has steps in acceleration that a jerk-limited follower cannot copy,
so it lags behind them; TOPPRA therefore uses only a share of the limits
(:data:`TOPPRA_SPEED_SHARE`, :data:`TOPPRA_ACCEL_SHARE`) and the follower has the rest to catch
up. Each tick the follower aims at the TOPPRA state a horizon ``h`` after its path clock ``τ``
(default ``h`` = the time to build up full acceleration, ``accel/jerk``), and asks Ruckig to
arrive there no sooner than ``h`` (``minimum_duration``). On a straight line at constant
speed that plan is the reference's own motion: zero steady-state error. If Ruckig needs longer
than ``h`` (the follower lags), that plan would arrive where the reference no longer is, and
replanning it every tick makes the follower brake in turns; so the horizon grows (×1.1 per
try) until Ruckig can arrive with the reference. Measured on the default pattern: 0.12 m
largest error, 0.006 m on the lines.

TOPPRA's grid: ``step_m`` apart on lines and at most :data:`ARC_GRID_RAD` of turn apart on
arcs, with a point at every junction of a line and an arc. TOPPRA meets its limits at the grid
points; between them its constant path acceleration is exact on lines, and on arcs the
direction turns by at most ``ARC_GRID_RAD``, which moves a velocity or acceleration component
by under 1 % of its limit (acceleration: at most ``0.75·ARC_GRID_RAD²`` = 0.75 %) — inside
the share kept back for tracking, so sampled TOPPRA states meet the full limits too. A long
line keeps its grid only near its ends (:func:`_cruise_zone_m`): in between, where every
constraint is constant, the time-optimal speed is the line's speed limit, and grid points
there would repeat it (TOPPRA's cost is per grid point: on the default pattern this halves
it). The timing keeps the full grid, each skipped point at its cruise's speed: the same
numbers as TOPPRA on the full grid (checked after solving: if a skipped middle is not at the
limit, the full grid is solved instead).

Frames: local NED metres; ``F`` is NED yawed about the down axis by ``frame_yaw_rad``
(radians, clockwise from north seen from above).
"""

from __future__ import annotations

import bisect
import functools
import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import ruckig
from numpy.typing import NDArray

from companion.config import Limits
from companion.coverage import Pattern, PatternPath
from companion.errors import TrajectoryError
from companion.toppra_lazy import toppra

__all__ = [
    "ARC_GRID_RAD",
    "TOPPRA_ACCEL_SHARE",
    "TOPPRA_SPEED_SHARE",
    "PathTrajectory",
    "SetpointGenerator",
    "State",
    "default_horizon_s",
    "plan_trajectory",
]

logger = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
FloatArray = NDArray[np.float64]

# Shares of the speed and acceleration limits TOPPRA may use; the rest is the follower's
# headroom to catch up after lagging behind a step of TOPPRA's acceleration (see module doc).
TOPPRA_SPEED_SHARE = 0.9
TOPPRA_ACCEL_SHARE = 0.7
# TOPPRA's grid on arcs: at most this much turn between two grid points, radians.
ARC_GRID_RAD = 0.1
# The follower's look-ahead grows by this factor, at most this many times, within one tick.
_HORIZON_GROWTH = 1.1
_MAX_HORIZON_TRIES = 40
# Clipped targets stay this far (relative) inside Ruckig's limits: round-off must not refuse.
_INSIDE = 1.0 - 1e-9
_SQRT_HALF = math.sqrt(0.5)
_ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class State:
    """A kinematic state in local NED: position m, velocity m/s, acceleration m/s²."""

    pos_ned_m: Vec3
    vel_ned_m_s: Vec3 = _ZERO
    acc_ned_m_s2: Vec3 = _ZERO


@dataclass(frozen=True)
class _AxisLimits:
    """Per-axis limits in the frame F (x, y horizontal, down), SI units."""

    v_max: tuple[float, float, float]
    v_min: tuple[float, float, float]
    a_max: tuple[float, float, float]
    j_max: tuple[float, float, float]


def _axis_limits(limits: Limits, speed_share: float = 1.0, accel_share: float = 1.0) -> _AxisLimits:
    """The box limits of the frame F (module doc), speeds and accelerations scaled."""
    v = speed_share * limits.speed_m_s * _SQRT_HALF
    a = accel_share * limits.accel_m_s2 * _SQRT_HALF
    j = limits.jerk_m_s3 * _SQRT_HALF
    return _AxisLimits(
        v_max=(v, v, speed_share * limits.descent_m_s),
        v_min=(-v, -v, -speed_share * limits.climb_m_s),
        a_max=(a, a, accel_share * limits.vertical_accel_m_s2),
        j_max=(j, j, limits.vertical_jerk_m_s3),
    )


def default_horizon_s(limits: Limits, period_s: float) -> float:
    """The follower's look-ahead: the time to build up full acceleration, seconds."""
    return max(
        limits.accel_m_s2 / limits.jerk_m_s3,
        limits.vertical_accel_m_s2 / limits.vertical_jerk_m_s3,
        2.0 * period_s,
    )


# ---------------------------------------------------------------------------------------------
# TOPPRA


class _FramePath(toppra.interpolator.AbstractGeometricPath):
    """The pattern's geometry in the frame F as TOPPRA's path (parameter: arc length, m)."""

    def __init__(self, path: PatternPath, frame_yaw_rad: float) -> None:
        self._path = path
        c, s = math.cos(frame_yaw_rad), math.sin(frame_yaw_rad)
        # Rows: the frame's x and y axes in NED; down unchanged.
        self._rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    def __call__(self, path_positions: Any, order: int = 0) -> FloatArray:
        out = self._path.eval_array(np.asarray(path_positions, dtype=float), order) @ self._rot.T
        return out[0] if np.isscalar(path_positions) else out

    @property
    def dof(self) -> int:
        return 3

    @property
    def path_interval(self) -> FloatArray:
        return np.array([0.0, self._path.length_m])

    @property
    def waypoints(self) -> None:
        return None


@dataclass(frozen=True, eq=False)
class PathTrajectory:
    """TOPPRA's timing of a pattern path: a pure function of time, from rest to rest.

    ``grid_s_m``: TOPPRA's grid (horizontal arc length, metres); ``grid_sd_m_s``: the path
    speed ds/dt at each grid point; ``grid_t_s``: the time at each grid point, seconds (the
    path acceleration is constant between grid points, as in TOPPRA's
    ``ParametrizeConstAccel``). ``frame_yaw_rad``: the frame F of the module doc, radians.
    ``planning_time_s``: how long planning took (``perf_counter``) and ``solved_points``: how
    many grid points TOPPRA solved (both for the benchmark only).
    """

    path: PatternPath
    grid_s_m: tuple[float, ...]
    grid_sd_m_s: tuple[float, ...]
    grid_t_s: tuple[float, ...]
    frame_yaw_rad: float
    planning_time_s: float
    solved_points: int

    @property
    def duration_s(self) -> float:
        return self.grid_t_s[-1]

    @property
    def length_m(self) -> float:
        """Horizontal length of the path, metres."""
        return self.path.length_m

    def arc_length_at(self, t_s: float) -> tuple[float, float, float]:
        """Arc length (m), path speed (m/s) and path acceleration (m/s²) at ``t_s`` seconds."""
        ts = self.grid_t_s
        if t_s <= 0.0:
            return 0.0, 0.0, 0.0
        if t_s >= ts[-1]:
            return self.grid_s_m[-1], 0.0, 0.0
        i = bisect.bisect_right(ts, t_s) - 1
        s0, s1 = self.grid_s_m[i], self.grid_s_m[i + 1]
        sd0, sd1 = self.grid_sd_m_s[i], self.grid_sd_m_s[i + 1]
        u = (sd1 * sd1 - sd0 * sd0) / (2.0 * (s1 - s0))
        dt = t_s - ts[i]
        return min(s0 + sd0 * dt + 0.5 * u * dt * dt, s1), sd0 + u * dt, u

    def state_at(self, t_s: float) -> State:
        """The trajectory's state ``t_s`` seconds after its start (clamped to its ends)."""
        s, sd, sdd = self.arc_length_at(t_s)
        p, d1, d2 = self.path.eval(s)
        sd2 = sd * sd
        return State(
            p,
            (d1[0] * sd, d1[1] * sd, d1[2] * sd),
            (d1[0] * sdd + d2[0] * sd2, d1[1] * sdd + d2[1] * sd2, d1[2] * sdd + d2[2] * sd2),
        )

    def time_at(self, s_m: float) -> float:
        """When the trajectory passes arc length ``s_m`` (clamped to the path), seconds."""
        ss = self.grid_s_m
        if s_m <= 0.0:
            return 0.0
        if s_m >= ss[-1]:
            return self.grid_t_s[-1]
        i = bisect.bisect_right(ss, s_m) - 1
        sd0, sd1 = self.grid_sd_m_s[i], self.grid_sd_m_s[i + 1]
        ds = s_m - ss[i]
        u = (sd1 * sd1 - sd0 * sd0) / (2.0 * (ss[i + 1] - ss[i]))
        sd = math.sqrt(max(sd0 * sd0 + 2.0 * u * ds, 0.0))
        return self.grid_t_s[i] + (2.0 * ds / (sd0 + sd) if sd0 + sd > 0.0 else 0.0)


def plan_trajectory(
    pattern: Pattern,
    limits: Limits,
    *,
    step_m: float | None = None,
    speed_share: float = TOPPRA_SPEED_SHARE,
    accel_share: float = TOPPRA_ACCEL_SHARE,
    skip_cruise: bool = True,
) -> PathTrajectory:
    """Time the whole pattern path with TOPPRA, from rest to rest.

    Args:
        pattern: the planned pattern; TOPPRA gets its exact line/arc geometry.
        limits: the vehicle's limits. TOPPRA keeps, per axis of the frame F (module doc):
            horizontal speed ``<= speed_share·speed/√2``, horizontal acceleration
            ``<= accel_share·accel/√2``, down velocity in
            ``[-speed_share·climb, speed_share·descent]``, vertical acceleration
            ``<= accel_share·vertical_accel``.
        step_m: grid spacing on lines, metres (default: the pattern's waypoint step).
        speed_share, accel_share: the shares of the limits TOPPRA may use, in (0, 1].
        skip_cruise: leave the middles of long lines, where the speed is at its limit, out of
            TOPPRA's grid (module doc); ``False``: the full grid, which gives the same timing.

    Raises:
        TrajectoryError: TOPPRA found no timing.
    """
    for name, share in (("speed_share", speed_share), ("accel_share", accel_share)):
        if not 0.0 < share <= 1.0:
            raise ValueError(f"{name} must be in (0, 1], got {share}")
    t0 = time.perf_counter()
    frame_yaw = pattern.line_yaw_rad - 0.25 * math.pi
    step = pattern.step_m if step_m is None else step_m
    lim = _axis_limits(limits, speed_share, accel_share)
    path = _FramePath(pattern.path, frame_yaw)
    grid, sd, solved = _solve_grid(pattern, path, lim, step, skip_cruise)
    sd, t = _grid_times(grid, sd, pattern.length_m)
    elapsed = time.perf_counter() - t0
    logger.debug("TOPPRA: %d grid points solved, %.1f s, %.1f ms", solved, t[-1], elapsed * 1e3)
    return PathTrajectory(
        path=pattern.path,
        grid_s_m=tuple(grid.tolist()),
        grid_sd_m_s=tuple(sd.tolist()),
        grid_t_s=tuple(t.tolist()),
        frame_yaw_rad=frame_yaw,
        planning_time_s=elapsed,
        solved_points=solved,
    )


def _solve_grid(
    pattern: Pattern, path: _FramePath, lim: _AxisLimits, step: float, skip_cruise: bool
) -> tuple[FloatArray, FloatArray | None, int]:
    """The full grid, TOPPRA's speed at each point (None: no timing), and how many it solved.

    With ``skip_cruise``, TOPPRA solves the grid without the middles of long lines, which are
    then filled in at their line's cruise speed; if a line does not cruise there, the full grid.
    """
    zone = _cruise_zone_m(pattern.path, lim, step) if skip_cruise else math.inf
    grid = pattern.path.breakpoints_m(ARC_GRID_RAD, step, line_end_zone_m=zone)
    sd = _toppra_speeds(path, grid, lim)
    if not skip_cruise:
        return grid, sd, grid.size
    solved = grid.size
    full = pattern.path.breakpoints_m(ARC_GRID_RAD, step)
    if sd is not None and _cruises(path, grid, sd, lim, step):
        # The full grid, each skipped point at the speed of the cruise it lies in.
        return full, sd[np.searchsorted(grid, full, side="right") - 1], solved
    # Not at the speed limit somewhere between two lines' end zones: the full grid.
    logger.debug("TOPPRA: a line does not cruise beyond %.1f m of its ends", zone)
    return full, _toppra_speeds(path, full, lim), solved + full.size


def _grid_times(
    grid: FloatArray, sd: FloatArray | None, length_m: float
) -> tuple[FloatArray, FloatArray]:
    """The path speeds (none below 0) and the time at each grid point (trapezoidal in s)."""
    if sd is None or not np.all(np.isfinite(sd)):
        raise TrajectoryError(f"TOPPRA found no timing for the {length_m:.0f} m path")
    sd = np.maximum(sd, 0.0)
    denom = sd[:-1] + sd[1:]
    if np.any(denom <= 0.0):
        raise TrajectoryError("TOPPRA's timing stops inside the path")
    return sd, np.concatenate([[0.0], np.cumsum(2.0 * np.diff(grid) / denom)])


@functools.lru_cache(maxsize=16)
def _toppra_constraints(lim: _AxisLimits) -> list[Any]:
    """TOPPRA's velocity and acceleration constraints for these limits.

    Made once per limits: they hold no path, and making them formats their bounds into
    strings, a millisecond of every plan.
    """
    return [
        toppra.constraint.JointVelocityConstraint(np.column_stack([lim.v_min, lim.v_max])),
        toppra.constraint.JointAccelerationConstraint(
            np.column_stack([[-a for a in lim.a_max], lim.a_max]),
            discretization_scheme=toppra.constraint.DiscretizationType.Interpolation,
        ),
    ]


def _toppra_speeds(path: _FramePath, grid: FloatArray, lim: _AxisLimits) -> FloatArray | None:
    """TOPPRA's path speed at each grid point, from rest to rest (``None``: no timing)."""
    instance = toppra.algorithm.TOPPRA(
        _toppra_constraints(lim),
        path,
        gridpoints=grid,
        solver_wrapper="seidel",
        parametrizer="ParametrizeConstAccel",
    )
    result = instance.compute_parameterization(0.0, 0.0)
    sd = None if result is None else result[1]
    return None if sd is None else np.asarray(sd, dtype=float)


def _cruise_zone_m(path: PatternPath, lim: _AxisLimits, step_m: float) -> float:
    """How far from a line's ends TOPPRA's grid must reach, metres (module doc, TOPPRA's grid).

    On a line every constraint is constant, so the time-optimal speed rises at the line's
    largest path acceleration to the line's speed limit and stays there until it must brake:
    a grid point in between would only repeat that limit. From rest, the rise takes at most
    ``v²/(2a)``, with ``v`` the largest path speed any direction allows (the horizontal box's
    diagonal) and ``a`` the smallest path acceleration any line's direction allows
    (a horizontal axis, or the vertical limit over the terrain's steepest slope); two grid
    steps more cover the grid's own rounding.
    """
    v = math.hypot(lim.v_max[0], lim.v_max[1])
    slope = math.hypot(path.down_grad_n, path.down_grad_e)
    a = min(lim.a_max[0], lim.a_max[2] / slope if slope > 0.0 else math.inf)
    return v * v / (2.0 * a) + 2.0 * step_m


def _cruises(
    path: _FramePath, grid: FloatArray, sd: FloatArray, lim: _AxisLimits, step_m: float
) -> bool:
    """Whether TOPPRA's speed is at the speed limit at both ends of every interval longer than
    a line step (the middles of long lines the grid skips), to 1e-6 of it (TOPPRA's solver
    stays about 1e-9 inside its limits)."""
    ds = np.diff(grid)
    for i in np.flatnonzero(ds > step_m * (1.0 + 1e-9)):
        mid = 0.5 * (grid[i] + grid[i + 1])
        d = path(mid, 1)
        cap = min(
            (hi / dk if dk > 0.0 else lo / dk)
            for dk, lo, hi in zip(d, lim.v_min, lim.v_max, strict=True)
            if dk != 0.0
        )
        if min(sd[i], sd[i + 1]) < cap * (1.0 - 1e-6):
            return False
    return True


# ---------------------------------------------------------------------------------------------
# Ruckig


def _clip_target_axis(
    v: float, a: float, v_min: float, v_max: float, a_max: float, j_max: float
) -> tuple[float, float]:
    """Clip one axis of a target (velocity, acceleration) into the set Ruckig accepts.

    Besides the bounds, a target reached while decelerating must have come from a velocity
    within the limits: ``v + a²/2j <= v_max`` when ``a < 0`` (mirrored when ``a > 0``).
    """
    v = min(max(v, v_min * _INSIDE), v_max * _INSIDE)
    a = min(max(a, -a_max * _INSIDE), a_max * _INSIDE)
    if a < 0.0:
        a = max(a, -math.sqrt(max(2.0 * j_max * (v_max - v), 0.0)) * _INSIDE)
    elif a > 0.0:
        a = min(a, math.sqrt(max(2.0 * j_max * (v - v_min), 0.0)) * _INSIDE)
    return v, a


class SetpointGenerator:
    """One jerk-limited setpoint per control tick, always from the last commanded state.

    Each call of :meth:`follow`, :meth:`goto` or :meth:`track_velocity` is one control tick:
    it advances the motion by one period and returns the new commanded :class:`State`. Any
    call may follow any other. The emitted stream meets ``limits`` (module doc): horizontal
    speed, acceleration and jerk norms, up and down speed, vertical acceleration and jerk.

    Args:
        limits: the vehicle's limits.
        period_s: the setpoint period, seconds (Ruckig's fixed ``delta_time``).
        start: the first commanded state (usually the vehicle at rest); its velocity and
            acceleration are clipped into the limits.
        frame_yaw_rad: the frame F, radians: pass the trajectory's ``frame_yaw_rad``, so that
            the pattern's lines get the full speed.
        horizon_s: how far ahead of its path clock :meth:`follow` aims at least, seconds
            (default :func:`default_horizon_s`).

    Raises:
        TrajectoryError: (from any tick) Ruckig reported an error it could not recover from.
    """

    def __init__(
        self,
        limits: Limits,
        period_s: float,
        start: State,
        frame_yaw_rad: float = 0.0,
        *,
        horizon_s: float | None = None,
    ) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.limits = limits
        self.period_s = period_s
        self.frame_yaw_rad = frame_yaw_rad
        self.horizon_s = max(
            default_horizon_s(limits, period_s) if horizon_s is None else horizon_s, period_s
        )
        self._cos, self._sin = math.cos(frame_yaw_rad), math.sin(frame_yaw_rad)
        self._lim = lim = _axis_limits(limits)
        self._otg = ruckig.Ruckig(3, period_s)
        self._out = ruckig.OutputParameter(3)
        self._inp = inp = ruckig.InputParameter(3)
        inp.max_velocity = list(lim.v_max)
        inp.min_velocity = list(lim.v_min)
        inp.max_acceleration = list(lim.a_max)
        inp.min_acceleration = [-a for a in lim.a_max]
        inp.max_jerk = list(lim.j_max)
        v, a = self._clip(self._to_frame(start.vel_ned_m_s), self._to_frame(start.acc_ned_m_s2))
        inp.current_position = list(self._to_frame(start.pos_ned_m))
        inp.current_velocity = v
        inp.current_acceleration = a
        self._state = State(self._to_ned(inp.current_position), self._to_ned(v), self._to_ned(a))
        self._mode = "start"
        self._finished = False
        self._target_key: tuple[object, ...] | None = None
        self._traj: PathTrajectory | None = None
        self._tau_s = 0.0
        self._joining = False

    # -- frames -----------------------------------------------------------------------------

    def _to_frame(self, v: Vec3) -> Vec3:
        c, s = self._cos, self._sin
        return (c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])

    def _to_ned(self, v: Any) -> Vec3:
        c, s = self._cos, self._sin
        return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])

    def _clip(self, v: Vec3, a: Vec3) -> tuple[list[float], list[float]]:
        lim = self._lim
        vv, aa = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i in range(3):
            vv[i], aa[i] = _clip_target_axis(
                v[i], a[i], lim.v_min[i], lim.v_max[i], lim.a_max[i], lim.j_max[i]
            )
        return vv, aa

    # -- what the caller reads --------------------------------------------------------------

    @property
    def state(self) -> State:
        """The last commanded state (NED)."""
        return self._state

    @property
    def finished(self) -> bool:
        """Whether the last tick met its wish: :meth:`goto`'s target reached, the wanted
        velocity of :meth:`track_velocity` reached, :meth:`follow` at its trajectory's end."""
        return self._finished

    @property
    def path_time_s(self) -> float:
        """The follower's path clock τ: the time on the followed trajectory, seconds."""
        return self._tau_s

    @property
    def joining(self) -> bool:
        """Whether :meth:`follow` is still moving onto its trajectory (τ held)."""
        return self._joining

    # -- the three wishes -------------------------------------------------------------------

    def start_following(self, traj: PathTrajectory, tau_s: float = 0.0) -> None:
        """Begin, or rejoin, following ``traj`` at its time ``tau_s``, seconds.

        The next :meth:`follow` ticks first move onto the trajectory's state at ``tau_s`` (a
        Ruckig motion to that moving state, τ held), then track the trajectory with τ
        advancing one period per tick.
        """
        self._traj = traj
        self._tau_s = min(max(tau_s, 0.0), traj.duration_s)
        self._joining = True
        self._finished = False

    def follow(self, traj: PathTrajectory | None = None) -> State:
        """One tick along the followed trajectory (see :meth:`start_following`).

        ``traj``: start following this trajectory from its beginning, if it is not already
        the one followed. After ticks of another wish, the first :meth:`follow` rejoins the
        trajectory where it was left (its state at the held τ), as after
        :meth:`start_following`.
        """
        if traj is not None and traj is not self._traj:
            self.start_following(traj, 0.0)
        tr = self._traj
        if tr is None:
            raise TrajectoryError("follow() before start_following(): no trajectory to follow")
        if self._mode not in ("follow", "join"):
            # Back from another wish: rejoin where the trajectory was left (τ held meanwhile).
            self._joining = True
        if self._joining:
            self._set_position_target(tr.state_at(self._tau_s), None)
            state = self._commit(self._calculate("join"))
            if self._finished:
                self._joining = self._finished = False
            return state
        # This tick's motion starts at the state that belongs to τ and ends one period later;
        # it must arrive at the reference no sooner than the horizon (module doc). At the
        # trajectory's end the target is its final rest state.
        tau = self._tau_s
        horizon = self.horizon_s
        result = None
        for _ in range(_MAX_HORIZON_TRIES):
            ahead = min(tau + horizon, tr.duration_s)
            lead = max(ahead - tau, self.period_s)
            self._set_position_target(tr.state_at(ahead), lead)
            result = self._calculate("follow")
            if ahead >= tr.duration_s or self._out.trajectory.duration <= lead * (1.0 + 1e-6):
                break
            horizon *= _HORIZON_GROWTH
        self._tau_s = min(tau + self.period_s, tr.duration_s)
        state = self._commit(result)
        self._finished = self._finished and self._tau_s >= tr.duration_s
        return state

    def goto(self, target: State) -> State:
        """One tick of a Ruckig motion to ``target`` (position interface).

        The target may move (a non-zero velocity: e.g. the pattern's state where it was left,
        to rejoin it). Its acceleration is not used: the motion arrives at zero acceleration,
        so that after :attr:`finished` it carries on straight at the target velocity until
        the caller switches (to :meth:`follow`, typically). A target velocity beyond the limits
        is clipped into them.
        """
        self._set_position_target(State(target.pos_ned_m, target.vel_ned_m_s, _ZERO), None)
        return self._commit(self._calculate("goto"))

    def track_velocity(self, vel_ned_m_s: Vec3) -> State:
        """One tick towards a wanted velocity, NED m/s (Ruckig's velocity interface).

        A horizontal velocity beyond the limits is scaled down into them, its direction kept:
        to ``speed_m_s`` along the pattern's lines and their perpendicular, to at least
        ``speed_m_s/√2`` in any direction (the box of the module doc). The vertical one is
        clipped to ``[-climb, descent]`` (down positive).
        """
        lim = self._lim
        x, y, z = self._to_frame(vel_ned_m_s)
        scale = max(abs(x), abs(y)) / (lim.v_max[0] * _INSIDE)
        if scale > 1.0:
            x, y = x / scale, y / scale
        z = min(max(z, lim.v_min[2] * _INSIDE), lim.v_max[2] * _INSIDE)
        key = ("velocity", x, y, z)
        if key != self._target_key:
            inp = self._inp
            inp.control_interface = ruckig.ControlInterface.Velocity
            inp.minimum_duration = None
            inp.target_velocity = [x, y, z]
            inp.target_acceleration = [0.0, 0.0, 0.0]
            self._target_key = key
        return self._commit(self._calculate("velocity"))

    # -- Ruckig -----------------------------------------------------------------------------

    def _set_position_target(self, target: State, minimum_duration: float | None) -> None:
        p = self._to_frame(target.pos_ned_m)
        v, a = self._clip(self._to_frame(target.vel_ned_m_s), self._to_frame(target.acc_ned_m_s2))
        key = ("position", p, *v, *a, minimum_duration)
        if key != self._target_key:
            # An unchanged input lets Ruckig continue its last trajectory without recomputing.
            inp = self._inp
            inp.control_interface = ruckig.ControlInterface.Position
            inp.minimum_duration = minimum_duration
            inp.target_position = list(p)
            inp.target_velocity = v
            inp.target_acceleration = a
            self._target_key = key

    def _calculate(self, mode: str) -> Any:
        """Ruckig's next step towards the current input (not yet committed)."""
        self._mode = mode
        try:
            result = self._otg.update(self._inp, self._out)
        except ruckig.RuckigError:
            result = ruckig.Result.ErrorSynchronizationCalculation
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            result = self._retry()
        return result

    def _retry(self) -> Any:
        """Ruckig's time synchronisation fails on rare round-off cases (two axes limiting at
        the same duration): retry with phase synchronisation, then with none (each axis on
        its own; the limits hold either way)."""
        inp, out = self._inp, self._out
        error = "no result"
        for sync in (ruckig.Synchronization.Phase, ruckig.Synchronization.No):
            inp.synchronization = sync
            try:
                result = self._otg.update(inp, out)
            except ruckig.RuckigError as exc:
                error = str(exc).strip().splitlines()[0]
                continue
            finally:
                inp.synchronization = ruckig.Synchronization.Time
            if result in (ruckig.Result.Working, ruckig.Result.Finished):
                logger.debug("Ruckig recovered with %s synchronisation", sync)
                return result
            error = str(result)
        raise TrajectoryError(f"Ruckig failed ({self._mode}): {error}")

    def _commit(self, result: Any) -> State:
        """Make Ruckig's calculated step the new commanded state."""
        out = self._out
        out.pass_to_input(self._inp)
        self._finished = result == ruckig.Result.Finished
        self._state = State(
            self._to_ned(out.new_position),
            self._to_ned(out.new_velocity),
            self._to_ned(out.new_acceleration),
        )
        return self._state
