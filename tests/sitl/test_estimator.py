"""The estimate between the truth and everything reported or flown on (sitl/estimator.py)."""

import math

import numpy as np
import pytest

from avalanche import TerrainPlane
from sitl.autopilot import guided
from sitl.autopilot.control import euler_from_quat
from sitl.autopilot.modes import Mode
from sitl.estimator import NavErrors
from sitl.vehicle import GPS_FIX_AFTER_S, NoiseModel, Vehicle

HOME_ALT_M = 2600.0
REALISTIC = NavErrors(
    gps_horizontal_m=0.8,
    gps_vertical_m=1.5,
    gps_tau_s=120.0,
    gps_latency_s=0.2,
    velocity_m_s=0.05,
    attitude_deg=0.3,
    heading_deg=2.0,
    baro_m=0.25,
)


def vehicle(nav: NavErrors, seed: int = 1) -> Vehicle:
    return Vehicle(
        terrain=TerrainPlane(HOME_ALT_M),
        home_alt_m=HOME_ALT_M,
        rng=np.random.default_rng(seed),
        noise=NoiseModel(nav=nav),
    )


def hovering(v: Vehicle, alt_m: float = 10.0) -> Vehicle:
    v.run_for(GPS_FIX_AFTER_S + 0.1)
    ap = v.autopilot
    assert ap.set_mode(Mode.GUIDED, v.time_s).ok
    assert ap.arm(v.time_s).ok
    assert ap.takeoff(alt_m, v.time_s).ok
    v.run_for(20.0)
    return v


def true_yaw(v: Vehicle) -> float:
    return euler_from_quat(v.state.quat)[2]


def test_the_vehicle_flies_on_its_estimate_not_on_the_truth() -> None:
    """A compass bias turns the true heading by the bias; the GNSS's wander moves the true
    position by the wander: the controller holds the *estimate* where it was told."""
    v = hovering(vehicle(NavErrors(gps_horizontal_m=2.0, heading_deg=10.0), seed=1))
    est = v.estimator
    assert abs(est.heading_error_rad) > math.radians(5.0)  # this seed's bias is not small
    est_yaw = euler_from_quat(est.attitude(v.state))[2]
    yaw_error = math.remainder(est_yaw - true_yaw(v), math.tau)
    assert yaw_error == pytest.approx(est.heading_error_rad, abs=1e-6)
    home_n, home_e, _ = v.autopilot.home_ned_m
    n_est, e_est, _ = est.position(v.state)
    assert math.hypot(n_est - home_n, e_est - home_e) < 0.3
    off = math.hypot(v.state.pos_n_m - n_est, v.state.pos_e_m - e_est)
    wander = est.gps_in_ekf
    assert off == pytest.approx(math.hypot(wander.x, wander.y), abs=1e-9) and off > 0.1


def test_the_height_is_the_barometers_and_the_raw_fix_is_late() -> None:
    v = hovering(vehicle(REALISTIC, seed=2))
    est = v.estimator
    assert est.position(v.state)[2] - v.state.pos_d_m == pytest.approx(est.baro.z, abs=1e-9)
    ap = v.autopilot
    target = guided.decode_local(
        type_mask=3527,
        frame=guided.Frame.LOCAL_NED,
        pos=(0.0, 0.0, 0.0),
        vel=(5.0, 0.0, 0.0),
        acc=(0.0, 0.0, 0.0),
        yaw=0.0,
        yaw_rate=0.0,
        current_pos_ned_m=v.estimate.pos_ned_m,
        current_yaw_rad=v.estimate.yaw_rad,
    )
    for _ in range(40):  # 8 s at 5 Hz: at speed
        assert ap.set_guided_target(target, v.time_s)
        v.run_for(0.2)
    fix = est.gnss_fix_ned_m()
    assert fix is not None
    # 0.2 s old when taken at 10 Hz (up to 0.1 s more by now), at 5 m/s: 1.0-1.5 m behind
    # the vehicle's (wander-shifted) position.
    lag = v.state.pos_n_m + est.gps.x - fix[0]  # the fix carries the receiver's own error
    assert 0.95 <= lag <= 1.55


def test_one_seed_one_set_of_errors() -> None:
    a, b = hovering(vehicle(REALISTIC, seed=7)), hovering(vehicle(REALISTIC, seed=7))
    assert a.estimate == b.estimate and a.state == b.state
    c = hovering(vehicle(REALISTIC, seed=8))
    assert c.estimate.pos_ned_m != a.estimate.pos_ned_m


def test_without_errors_the_estimate_is_the_truth() -> None:
    v = hovering(vehicle(NavErrors()))
    s, est = v.state, v.estimator
    assert est.position(s) == s.pos_ned_m and est.velocity_of(s) == s.vel_ned_m_s
    assert est.attitude(s) == s.quat
