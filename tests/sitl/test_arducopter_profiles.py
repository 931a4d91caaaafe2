"""Motion profiles ArduCopter 4.6 flies, against analytic cases: BRAKE's speed decay, the
take-off's ground run.

Each follows from ArduCopter's source and its parameters (named as ArduCopter names them);
the conformance benchmark (``benchmarks/bench_conformance.py``) compares the same responses
with ArduCopter's own SITL.
"""

import math

import numpy as np
import pytest

from avalanche import TerrainPlane
from sitl.autopilot import control as ctl
from sitl.autopilot import guided
from sitl.autopilot.core import (
    ARMING_DELAY_S,
    BRAKE_MODE_DECEL_RATE_M_S2,
    Autopilot,
    _brake_limits,
)
from sitl.autopilot.modes import LandedState, Mode
from sitl.autopilot.params import ParamStore
from sitl.vehicle import GPS_FIX_AFTER_S, Vehicle

HOME_ALT_M = 2600.0
DT_S = 0.01


def vehicle(**params: float) -> Vehicle:
    store = ParamStore()
    for name, value in params.items():
        store.set(name, value)
    v = Vehicle(
        terrain=TerrainPlane.flat(HOME_ALT_M),
        home_alt_m=HOME_ALT_M,
        rng=np.random.default_rng(1),
        params=store,
    )
    v.run_for(GPS_FIX_AFTER_S + 0.1)
    return v


def height(v: Vehicle) -> float:
    return v.ground_down_m(v.state.pos_n_m, v.state.pos_e_m) - v.state.pos_d_m


def hover_throttle(v: Vehicle) -> float:
    return v.airframe.weight_n / (4.0 * v.airframe.thrust_max_n)


RISE_1CM_S = 0.2
"""From the hover throttle to 1 cm up: the thrust's excess grows at g·0.5/hover ≈ 11 m/s³
(h = j·t³/6: 0.18 s), and the motors lag a little."""


def armed_in_guided(v: Vehicle) -> Autopilot:
    """``v`` in GUIDED and armed, on the ground: its autopilot."""
    ap = v.autopilot
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok
    assert ap.arm(v.time_s).ok
    return ap


def until(v: Vehicle, cond, timeout_s: float) -> float:
    t0 = v.time_s
    while not cond(v):
        assert v.time_s - t0 < timeout_s, f"not within {timeout_s} s"
        v.tick()
    return v.time_s - t0


# --- BRAKE ----------------------------------------------------------------------------------

DEFAULT_LIMITS = ctl.MotionLimits(10.0, 2.5, 1.5, 2.5, 1.0, 5.0, 5.0)
"""WPNAV_SPEED, _UP, _DN, WPNAV_ACCEL, WPNAV_ACCEL_Z, PSC_JERK_XY, PSC_JERK_Z (defaults)."""


def test_brake_keeps_psc_jerk_and_decelerates_at_brake_mode_decel_rate() -> None:
    lim = _brake_limits(DEFAULT_LIMITS, 10.0)
    assert lim.jerk_xy_m_s3 == DEFAULT_LIMITS.jerk_xy_m_s3 == 5.0
    assert lim.accel_xy_m_s2 == BRAKE_MODE_DECEL_RATE_M_S2 == 7.5
    assert lim.speed_xy_m_s == 10.0


def test_brake_decays_with_the_shapers_time_constant() -> None:
    """From 10 m/s: the deceleration grows at PSC_JERK_XY (5 m/s³) until it meets the
    shaper's K·v (K = PSC_JERK_XY / BRAKE_MODE_DECEL_RATE = 2/3 s⁻¹): 5t = K(10 − 2.5t²)
    at t = 1 s, v = 7.5 m/s; from there v = 7.5·exp(−(t − 1)/1.5). The distance to rest:
    ∫₀¹(10 − 2.5t²)dt + 7.5·1.5 = 20.42 m."""
    lim = _brake_limits(DEFAULT_LIMITS, 10.0)
    ref = ctl.Reference(0.0, 0.0, 0.0, 10.0)
    speeds = {}
    for i in range(1, 2001):
        ref = ctl.shape_reference(ref, None, (0.0, 0.0, 0.0), lim, 1.0, DT_S)
        speeds[i] = ref.vn
    assert speeds[100] == pytest.approx(7.5, abs=0.05)
    for t in (2.0, 3.0, 5.0, 8.0):
        assert speeds[round(t / DT_S)] == pytest.approx(7.5 * math.exp(-(t - 1.0) / 1.5), rel=0.03)
    assert min(speeds.values()) > -1e-6  # no backwards overshoot
    assert ref.pn == pytest.approx(10.0 - 2.5 / 3.0 + 7.5 * 1.5, abs=0.3)


def test_brake_from_10_m_s_stops_as_arducopter_does() -> None:
    """A flying vehicle at WPNAV_SPEED (10 m/s) switched to BRAKE: its 90 %–10 % speed fall
    takes about the reference's (from 9 to 7.5 m/s in the jerk phase, then 1.5·ln 7.5 s: 3.4 s
    in all), it stops within about 20.4 m (ArduCopter 4.6.3's SITL: 3.06 s, 20.6 m) and does
    not come back."""
    v = vehicle()
    ap = armed_in_guided(v)
    assert ap.takeoff(10.0, v.time_s).ok
    until(v, lambda v: abs(height(v) - 10.0) < 0.05 and not ap.taking_off, 30.0)
    target = guided.decode_local(
        type_mask=3576,
        frame=guided.Frame.LOCAL_NED,
        pos=(10_000.0, 0.0, v.state.pos_d_m),
        vel=(0.0, 0.0, 0.0),
        acc=(0.0, 0.0, 0.0),
        yaw=0.0,
        yaw_rate=0.0,
        current_pos_ned_m=v.estimate.pos_ned_m,
        current_yaw_rad=v.estimate.yaw_rad,
    )
    assert ap.set_guided_target(target, v.time_s)
    v.run_for(20.0)
    assert v.state.vel_n_m_s == pytest.approx(10.0, abs=0.1)
    assert ap.set_mode(Mode.BRAKE, v.time_s).ok
    n0, t0 = v.state.pos_n_m, v.time_s
    t90 = until(v, lambda v: v.state.vel_n_m_s <= 9.0, 5.0)
    t10 = until(v, lambda v: v.state.vel_n_m_s <= 1.0, 10.0)
    assert t10 == pytest.approx(3.4, abs=0.4)
    slowest = 0.0
    for _ in range(v.clock.ticks(8.0)):
        v.tick()
        slowest = min(slowest, v.state.vel_n_m_s)
    assert v.state.pos_n_m - n0 == pytest.approx(20.4, abs=1.5)
    assert slowest > -0.3
    assert abs(v.state.vel_n_m_s) < 0.1 and v.time_s - t0 > t90


# --- the take-off's ground run ---------------------------------------------------------------


def test_takeoff_stays_on_the_ground_through_the_throttle_ramp() -> None:
    """NAV_TAKEOFF right after arming: the motors wait ARMING_DELAY_SEC (2 s), spool up for
    MOT_SPOOL_TIME (0.5 s), then the throttle rises by 1/TKOFF_SLEW_TIME (0.5) a second; the
    vehicle lifts once the thrust passes its weight, at the hover throttle: 2 + 0.5 +
    2·hover s after the command. Until it climbs it is landed (ON_GROUND)."""
    v = vehicle()
    ap = armed_in_guided(v)
    assert ap.takeoff(10.0, v.time_s).ok
    lift_s = ARMING_DELAY_S + 0.5 + 2.0 * hover_throttle(v)
    t0 = v.time_s
    while v.time_s - t0 < lift_s - 0.05:
        v.tick()
        assert height(v) < 0.01
        assert ap.landed and ap.landed_state is LandedState.ON_GROUND
    t = until(v, lambda v: ap.landed_state is LandedState.TAKEOFF, 2.0)
    # It leaves the ground at the hover throttle and is no longer landed once it climbs at a
    # tenth of WPNAV_SPEED_UP (0.25 m/s), a fraction of a second later.
    assert v.time_s - t0 == pytest.approx(lift_s + 0.2, abs=0.2)
    assert t < 0.5 and not ap.landed
    until(v, lambda v: abs(height(v) - 10.0) < 0.5, 15.0)


def test_a_takeoff_long_after_arming_only_spools_up_and_ramps() -> None:
    v = vehicle()
    ap = armed_in_guided(v)
    v.run_for(5.0)
    assert ap.takeoff(10.0, v.time_s).ok
    t = until(v, lambda v: height(v) > 0.01, 5.0)
    assert t == pytest.approx(0.5 + 2.0 * hover_throttle(v) + RISE_1CM_S, abs=0.1)


def test_the_ramp_ends_at_tkoff_thr_max() -> None:
    """With TKOFF_THR_MAX below the hover throttle the ramp stops there (2 + 0.5 + 2·0.3 s)
    without the vehicle having moved: it is then flying, and its controllers lift it."""
    v = vehicle(TKOFF_THR_MAX=0.3)
    ap = armed_in_guided(v)
    assert ap.takeoff(10.0, v.time_s).ok
    t = until(v, lambda v: not ap.landed, 5.0)
    assert t == pytest.approx(ARMING_DELAY_S + 0.5 + 0.6, abs=0.05)
    assert height(v) < 0.01
    until(v, lambda v: abs(height(v) - 10.0) < 0.5, 15.0)


def test_a_takeoff_asked_again_during_the_ground_run_carries_on() -> None:
    v = vehicle()
    ap = armed_in_guided(v)
    assert ap.takeoff(10.0, v.time_s).ok
    v.run_for(2.8)
    assert ap.takeoff(10.0, v.time_s).ok  # a retry whose answer was lost
    t = until(v, lambda v: height(v) > 0.01, 3.0)
    lift_s = ARMING_DELAY_S + 0.5 + 2.0 * hover_throttle(v) + RISE_1CM_S
    assert 2.8 + t == pytest.approx(lift_s, abs=0.1)
