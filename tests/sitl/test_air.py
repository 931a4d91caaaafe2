"""The air and the pack, against analytic cases and published figures: the 1976 atmosphere,
ArduPilot's drag calibration, terminal speeds under quadratic drag, the hover throttle as the
air thins and the pack sags, ArduPilot's thrust compensation, and the reference held back
while the lean angle limits the vehicle.

The models are described in ``sitl.airframe`` (air, thrust, drag), ``sitl.battery`` (the
pack) and ``sitl.autopilot`` (the compensation, ``hold_back_xy``).
"""

import dataclasses
import math

import numpy as np
import pytest

from avalanche import TerrainPlane
from sitl.airframe import (
    AP_DISC_AREA_M2,
    AP_FRAME_MASS_KG,
    AP_MDRAG_COEF,
    AP_REF_ALT_M,
    AP_REF_ANGLE_DEG,
    AP_REF_SPEED_M_S,
    GRAVITY_M_S2,
    SEA_LEVEL_DENSITY_KG_M3,
    Airframe,
    air_density_kg_m3,
    ardupilot_area_cd,
)
from sitl.autopilot import control as ctl
from sitl.autopilot.control import PositionState, Reference
from sitl.autopilot.core import Autopilot
from sitl.autopilot.modes import Mode
from sitl.autopilot.params import ParamStore
from sitl.battery import AVIONICS_W, INTERNAL_RESISTANCE_OHM, BatteryState, battery_step
from sitl.physics import RigidBodyState, make_step, specific_force_ned
from sitl.vehicle import Vehicle

AF = Airframe()
DT_S = 1.0 / 400.0
NO_WIND = (0.0, 0.0, 0.0)
FAR_BELOW = 1e9
HOME_ALT_M = 2600.0


# --- the 1976 atmosphere ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("alt_m", "rho"),
    # U.S. Standard Atmosphere 1976, Table I (geometric altitude): density, kg/m³.
    [
        (0.0, 1.2250),
        (500.0, 1.1673),
        (600.0, 1.1560),
        (1000.0, 1.1117),
        (2000.0, 1.0066),
        (2500.0, 0.95695),
        (2600.0, 0.94726),
        (5000.0, 0.73643),
        (11000.0, 0.36480),
        (15000.0, 0.19476),
    ],
)
def test_air_density_is_the_1976_standard_atmosphere(alt_m: float, rho: float) -> None:
    assert air_density_kg_m3(alt_m) == pytest.approx(rho, rel=2e-4)


def test_air_density_at_ardupilots_reference_altitude() -> None:
    """``SIM_Frame``'s drag test was flown at ``refAlt`` 593 m: 1.157 kg/m³, between the
    table's 550 m (1.1616) and 600 m (1.1560)."""
    assert air_density_kg_m3(AP_REF_ALT_M) == pytest.approx(1.157, abs=5e-4)
    assert air_density_kg_m3(600.0) < air_density_kg_m3(AP_REF_ALT_M) < air_density_kg_m3(550.0)


def test_air_density_at_the_default_home_is_under_the_sea_levels() -> None:
    """The default home's 2600 m: 0.947 kg/m³, 77 % of sea level's (0.957 is 2500 m's)."""
    assert air_density_kg_m3(2600.0) == pytest.approx(0.9473, abs=5e-4)
    assert air_density_kg_m3(2600.0) / SEA_LEVEL_DENSITY_KG_M3 == pytest.approx(0.7733, abs=5e-4)


def test_the_physics_uses_the_same_density_on_both_sides_of_the_tropopause() -> None:
    """The step's inlined troposphere and the function agree; above 11 km, no complex powers."""
    for home_alt_m in (0.0, 2600.0, 10_990.0, 25_000.0):
        step = make_step(AF, DT_S, home_alt_m)
        # At rest in a 10 m/s wind from the north, rotors stopped: one step's drag is ½ρ·CdA·v².
        s = RigidBodyState.at_rest((0.0, 0.0, -20.0))
        new = step(s, (0.0,) * 4, (-10.0, 0.0, 0.0), FAR_BELOW)
        drag_acc = -new.vel_n_m_s / DT_S
        rho = air_density_kg_m3(home_alt_m + 20.0)
        assert drag_acc == pytest.approx(0.5 * rho * AF.drag_area_m2 * 100.0 / AF.mass_kg)


# --- drag, calibrated to ArduPilot's SITL frame -----------------------------------------------


def test_ardupilots_area_cd_is_what_its_sitl_prints() -> None:
    """ArduCopter 4.6.3's SITL (``--model +``) prints at start-up, from ``Frame::init``:
    ``Suggested EK3_DRAG_BCOEF_* = 17.209, EK3_DRAG_MCOEF = 0.209``: mass / areaCd and the
    momentum drag per unit mass and airspeed at the reference test, scaled to sea level."""
    assert AP_FRAME_MASS_KG / ardupilot_area_cd() == pytest.approx(17.209, abs=5e-4)
    tilt = math.radians(AP_REF_ANGLE_DEG)
    rho = air_density_kg_m3(AP_REF_ALT_M)
    thrust = AP_FRAME_MASS_KG * GRAVITY_M_S2 / math.cos(tilt)
    airspeed_bf = AP_REF_SPEED_M_S * math.cos(tilt)
    momentum = math.cos(tilt) * AP_MDRAG_COEF * airspeed_bf * math.sqrt(thrust * rho * 0.385)
    mcoef = momentum / (AP_FRAME_MASS_KG * airspeed_bf) * math.sqrt(1.225 / rho)
    assert mcoef == pytest.approx(0.209, abs=5e-4)


def ardupilot_drag_n(speed_m_s: float, rho: float, thrust_n: float) -> tuple[float, float]:
    """ArduPilot's default frame (3.0 kg) level, flying ``speed_m_s`` through still air:
    ``Frame::calculate_forces``' body drag and ``Motor::calculate_forces``' momentum drag of
    four untilted rotors sharing ``thrust_n``."""
    body = ardupilot_area_cd() * 0.5 * rho * speed_m_s**2
    factor = AP_MDRAG_COEF * math.sqrt(rho * AP_DISC_AREA_M2 / 4.0)
    momentum = 4.0 * factor * speed_m_s * math.sqrt(thrust_n / 4.0)
    return body, momentum


@pytest.mark.parametrize("alt_m", [0.0, 593.0, 2600.0])
@pytest.mark.parametrize("speed_m_s", [5.0, 10.0, 15.0])
def test_drag_per_kilogram_is_ardupilots_default_frames(alt_m: float, speed_m_s: float) -> None:
    """Level, at hover thrust, flying through still air: this 2 kg airframe's body drag and
    momentum drag per kilogram are those of ArduPilot's 3 kg frame. At 10 m/s and 2600 m:
    body drag 5.50 N here, 8.26 N there (2.75 m/s² both), momentum drag 4.37 N / 6.55 N
    (2.18 m/s²): 4.94 m/s² in all, where the linear drag before was 1.25 m/s²."""
    rho = air_density_kg_m3(alt_m)
    ap_body, ap_momentum = ardupilot_drag_n(speed_m_s, rho, AP_FRAME_MASS_KG * GRAVITY_M_S2)
    w = math.sqrt(AF.hover_fraction_at(alt_m, AF.voltage_max_v))
    s = RigidBodyState.at_rest((0.0, 0.0, 0.0))._replace(
        vel_n_m_s=speed_m_s, rotor1=w, rotor2=w, rotor3=w, rotor4=w
    )
    fn, _, fd = specific_force_ned(s, NO_WIND, AF, home_alt_m=alt_m)
    assert fd == pytest.approx(-GRAVITY_M_S2, rel=1e-9)  # level: the drag is all horizontal
    assert -fn == pytest.approx((ap_body + ap_momentum) / AP_FRAME_MASS_KG, rel=1e-6)
    body_only = dataclasses.replace(AF, momentum_drag_coef=0.0)
    fn_body, _, _ = specific_force_ned(s, NO_WIND, body_only, home_alt_m=alt_m)
    assert -fn_body * AF.mass_kg == pytest.approx(ap_body * AF.mass_kg / AP_FRAME_MASS_KG)
    if (alt_m, speed_m_s) == (2600.0, 10.0):
        assert -fn_body * AF.mass_kg == pytest.approx(5.50, abs=0.005)
        assert ap_body == pytest.approx(8.26, abs=0.005)
        assert -fn == pytest.approx(4.94, abs=0.005)


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_body_drag_opposes_the_air_and_grows_with_its_square(axis: int, sign: float) -> None:
    """Level, rotors stopped (no thrust, so no momentum drag): along each body axis the drag
    is −½ρ·CdA·v|v|, against the air-relative velocity; twice the speed, four times the drag;
    and flying at v through still air is the same force as hovering in a wind of −v."""
    rho = air_density_kg_m3(HOME_ALT_M)
    s0 = RigidBodyState.at_rest((0.0, 0.0, 0.0))
    forces = []
    for speed in (3.0, 6.0, 12.0):
        vel = [0.0, 0.0, 0.0]
        vel[axis] = sign * speed
        moving = s0._replace(vel_n_m_s=vel[0], vel_e_m_s=vel[1], vel_d_m_s=vel[2])
        f = specific_force_ned(moving, NO_WIND, AF, home_alt_m=HOME_ALT_M)
        wind = (-vel[0], -vel[1], -vel[2])
        assert specific_force_ned(s0, wind, AF, home_alt_m=HOME_ALT_M) == pytest.approx(f)
        others = [f[i] for i in range(3) if i != axis]
        assert others == pytest.approx([0.0, 0.0], abs=1e-12)
        assert f[axis] * sign < 0.0  # against the motion
        expected = 0.5 * rho * AF.drag_area_m2 * speed * speed / AF.mass_kg
        assert abs(f[axis]) == pytest.approx(expected, rel=1e-12)
        forces.append(abs(f[axis]))
    assert forces[1] / forces[0] == pytest.approx(4.0) and forces[2] / forces[1] == pytest.approx(
        4.0
    )


def test_momentum_drag_is_linear_in_the_airspeed_and_grows_with_root_thrust() -> None:
    """``SIM_Motor``'s momentum drag, alone (no body drag): −k√(ρA_r)√T_r·v per rotor, so
    twice the airspeed twice the drag, four times the thrust twice the drag."""
    no_body = dataclasses.replace(AF, drag_area_m2=0.0)
    rho = air_density_kg_m3(HOME_ALT_M)

    def drag(speed: float, fraction: float) -> float:
        w = math.sqrt(fraction)
        s = RigidBodyState.at_rest((0.0, 0.0, 0.0))._replace(
            vel_e_m_s=speed, rotor1=w, rotor2=w, rotor3=w, rotor4=w
        )
        return specific_force_ned(s, NO_WIND, no_body, home_alt_m=HOME_ALT_M)[1]

    h = AF.hover_fraction_at(HOME_ALT_M, AF.voltage_max_v)
    assert drag(4.0, h) < 0.0
    assert drag(8.0, h) == pytest.approx(2.0 * drag(4.0, h))
    assert drag(4.0, h) == pytest.approx(2.0 * drag(4.0, h / 4.0))
    rotor_thrust = AF.weight_n / 4.0
    per_rotor = AF.momentum_drag_coef * math.sqrt(rho * AF.rotor_disc_area_m2 / 4.0 * rotor_thrust)
    assert drag(4.0, h) == pytest.approx(-4.0 * per_rotor * 4.0 / AF.mass_kg)


def test_free_fall_reaches_the_quadratic_terminal_speed() -> None:
    """Motors off: v_t = √(2 m g / (ρ CdA)) at the density it falls through (25.9 m/s at
    2.6 km). The density rises as it falls, 0.03 % a second, and the speed lags its terminal
    value by about v_t/2g of that: well under 0.1 %."""
    step = make_step(AF, DT_S, HOME_ALT_M)
    s = RigidBodyState.at_rest((0.0, 0.0, -500.0))
    for _ in range(round(30.0 / DT_S)):
        s = step(s, (0.0,) * 4, NO_WIND, FAR_BELOW)
    rho = air_density_kg_m3(HOME_ALT_M - s.pos_d_m)
    terminal = math.sqrt(2.0 * AF.mass_kg * GRAVITY_M_S2 / (rho * AF.drag_area_m2))
    assert s.vel_d_m_s == pytest.approx(terminal, rel=1e-3)


def level_flight(tilt_rad: float, rho: float, af: Airframe) -> tuple[float, float]:
    """The speed and total thrust of steady level flight at a fixed forward tilt, from the force
    balance written out: body drag −½ρ·CdA·v_b|v_b| per body axis (v_b = v cos θ forward,
    −v sin θ along the body's down axis), momentum drag −k√(ρ A T)·v, thrust T along −z."""
    c, s = math.cos(tilt_rad), math.sin(tilt_rad)
    k = 0.5 * rho * af.drag_area_m2
    weight = af.mass_kg * GRAVITY_M_S2

    def thrust(v: float) -> float:  # the vertical balance
        return (weight + k * v * v * s * c * (s - c)) / c

    def north(v: float) -> float:  # the horizontal balance
        t = thrust(v)
        momentum = af.momentum_drag_coef * math.sqrt(rho * af.rotor_disc_area_m2 * t) * v
        return t * s - k * v * v * (c**3 + s**3) - momentum

    lo, hi = 0.0, 60.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if north(mid) > 0.0 else (lo, mid)
    return lo, thrust(lo)


@pytest.mark.parametrize(("tilt_deg", "speed_m_s"), [(10.2, 5.0), (25.7, 10.0), (40.6, 15.0)])
def test_terminal_speed_at_a_fixed_lean(tilt_deg: float, speed_m_s: float) -> None:
    """Held at a forward tilt with the thrust of level flight, the vehicle accelerates from a
    hover to the speed where drag balances thrust, and holds its height: at 2600 m 5, 10 and
    15 m/s at 10.2°, 25.7° and 40.6° (ArduCopter 4.6.3's SITL at 2600 m: 10.1° at 4.98 m/s,
    25.6° at 9.99 m/s)."""
    tilt = math.radians(tilt_deg)
    alt_m = HOME_ALT_M + 20.0
    v_level, thrust = level_flight(tilt, air_density_kg_m3(alt_m), AF)
    assert v_level == pytest.approx(speed_m_s, abs=0.05)
    q = ctl.quat_from_euler(0.0, -tilt, 0.0)  # nose down: thrust forward (north)
    fraction = thrust / 4.0 / (AF.thrust_max_n * AF.thrust_scale(alt_m, AF.voltage_max_v))
    w = math.sqrt(fraction)
    s = RigidBodyState.at_rest((0.0, 0.0, -20.0))._replace(
        qw=q[0], qx=q[1], qy=q[2], qz=q[3], rotor1=w, rotor2=w, rotor3=w, rotor4=w
    )
    step = make_step(AF, DT_S, HOME_ALT_M)
    for _ in range(round(60.0 / DT_S)):
        s = step(s, (fraction,) * 4, NO_WIND, FAR_BELOW)
    # The thrust is fixed, so only the density (0.01 % a metre) brings the height back: after
    # the start's transient the vehicle creeps back at millimetres a second, its speed within
    # 0.03 % of the balance.
    assert s.vel_n_m_s == pytest.approx(v_level, rel=5e-4)
    assert abs(s.vel_d_m_s) < 0.01 and abs(s.vel_e_m_s) < 1e-9
    assert abs(s.pos_d_m + 20.0) < 4.0


def test_specific_force_is_what_the_step_integrates() -> None:
    """The accelerometer's formula and the step's inlined one are the same forces."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = ctl.quat_from_euler(*rng.uniform(-0.6, 0.6, 3))
        w = rng.uniform(0.3, 0.9, 4)
        s = RigidBodyState.at_rest((0.0, 0.0, -30.0))._replace(
            vel_n_m_s=rng.uniform(-12, 12),
            vel_e_m_s=rng.uniform(-12, 12),
            vel_d_m_s=rng.uniform(-4, 4),
            qw=q[0],
            qx=q[1],
            qy=q[2],
            qz=q[3],
            rotor1=w[0],
            rotor2=w[1],
            rotor3=w[2],
            rotor4=w[3],
        )
        wn, we, wd = (float(x) for x in rng.uniform(-8, 8, 3))
        wind = (wn, we, wd)
        volts = float(rng.uniform(13.5, 16.8))
        cmd = tuple(float(x * x) for x in w)  # rotors already at the commanded speed
        new = make_step(AF, DT_S, HOME_ALT_M)(s, cmd, wind, FAR_BELOW, volts)
        f = specific_force_ned(s, wind, AF, home_alt_m=HOME_ALT_M, battery_v=volts)
        dv = [(b - a) / DT_S for a, b in zip(s.vel_ned_m_s, new.vel_ned_m_s, strict=True)]
        assert dv == pytest.approx([f[0], f[1], f[2] + GRAVITY_M_S2], rel=1e-9, abs=1e-9)


# --- thrust: density and voltage --------------------------------------------------------------


def test_thrust_scales_with_density_and_voltage_squared() -> None:
    """SIM_Motor's ½ρA·v_out², v_out ∝ V/V_max: 77 % at 2600 m, 78 % of that at 14.8 V."""
    assert AF.thrust_scale(0.0, AF.voltage_max_v) == 1.0
    assert AF.thrust_scale(2600.0, AF.voltage_max_v) == pytest.approx(0.7733, abs=5e-4)
    assert AF.thrust_scale(0.0, 14.8) == pytest.approx((14.8 / 16.8) ** 2)
    assert AF.thrust_scale(2600.0, 14.8) == pytest.approx(0.7733 * 0.7761, abs=5e-4)


def test_hover_throttle_rises_as_the_air_thins_and_the_pack_sags() -> None:
    full = AF.voltage_max_v
    h0 = AF.hover_fraction_at(0.0, full)
    assert h0 == pytest.approx(AF.hover_thrust_fraction)
    by_alt = [AF.hover_fraction_at(alt, full) for alt in (0.0, 1000.0, 2600.0, 4000.0)]
    assert by_alt == sorted(by_alt) and len(set(by_alt)) == 4
    assert by_alt[2] == pytest.approx(h0 * SEA_LEVEL_DENSITY_KG_M3 / air_density_kg_m3(2600.0))
    by_volt = [AF.hover_fraction_at(2600.0, v) for v in (16.8, 15.6, 14.8, 13.2)]
    assert by_volt == sorted(by_volt) and len(set(by_volt)) == 4
    assert by_volt[3] == pytest.approx(by_alt[2] * (16.8 / 13.2) ** 2)


@pytest.mark.parametrize("volts", [16.8, 14.8])
@pytest.mark.parametrize("home_alt_m", [0.0, 2600.0])
def test_the_hover_fraction_at_altitude_and_voltage_holds_the_height(
    home_alt_m: float, volts: float
) -> None:
    step = make_step(AF, DT_S, home_alt_m)
    h = AF.hover_fraction_at(home_alt_m + 10.0, volts)
    w = math.sqrt(h)
    s0 = RigidBodyState.at_rest((0.0, 0.0, -10.0))._replace(rotor1=w, rotor2=w, rotor3=w, rotor4=w)
    s, low = s0, s0
    for _ in range(round(5.0 / DT_S)):
        s = step(s, (h,) * 4, NO_WIND, FAR_BELOW, volts)
        # The sea-level, full-pack fraction is not enough anywhere else: it sinks.
        low = step(low, (AF.hover_thrust_fraction,) * 4, NO_WIND, FAR_BELOW, volts)
    assert abs(s.pos_d_m - s0.pos_d_m) < 1e-6
    if (home_alt_m, volts) != (0.0, 16.8):
        assert low.pos_d_m - s0.pos_d_m > 0.5


def test_a_flying_vehicle_hovers_on_the_throttle_the_air_and_pack_need() -> None:
    """Closed loop, on ArduCopter's compensation: the mean motor command of a hover is the
    hover fraction of the altitude and the pack's voltage under load, higher at 2600 m."""
    commands = {}
    for home_alt_m in (0.0, 2600.0):
        v = Vehicle(
            terrain=TerrainPlane.flat(home_alt_m),
            home_alt_m=home_alt_m,
            rng=np.random.default_rng(1),
        )
        v.run_for(2.5)
        ap = v.autopilot
        assert ap.set_mode(Mode.GUIDED, v.time_s).ok
        assert ap.arm(v.time_s).ok
        assert ap.takeoff(10.0, v.time_s).ok
        v.run_for(20.0)
        s = v.state
        mean_cmd = sum(w * w for w in (s.rotor1, s.rotor2, s.rotor3, s.rotor4)) / 4.0
        expected = AF.hover_fraction_at(home_alt_m - s.pos_d_m, v.battery.voltage_v)
        assert mean_cmd == pytest.approx(expected, rel=2e-3)
        commands[home_alt_m] = mean_cmd
    assert commands[2600.0] > 1.25 * commands[0.0]


# --- the pack ---------------------------------------------------------------------------------


def hover_draw(rho: float) -> BatteryState:
    thrust = AF.weight_n / 4.0
    return battery_step(BatteryState(), (thrust,) * 4, 10_000.0, 0.1, rho)


def test_hover_current_rises_in_thin_air_by_momentum_theory() -> None:
    """Induced power T^1.5/√(2ρA): √(ρ0/ρ) more at 2600 m, 13.7 %; 17.4 A at sea level."""
    sea, high = hover_draw(SEA_LEVEL_DENSITY_KG_M3), hover_draw(air_density_kg_m3(2600.0))
    assert sea.current_a == pytest.approx(17.4, abs=0.1)
    assert high.current_a == pytest.approx(19.8, abs=0.1)
    # The pack delivers I·V; the avionics' share does not change with the air.
    rotor_w = [b.current_a * b.voltage_v - AVIONICS_W for b in (sea, high)]
    assert rotor_w[1] / rotor_w[0] == pytest.approx(
        math.sqrt(SEA_LEVEL_DENSITY_KG_M3 / 0.94726), rel=1e-3
    )
    # The voltage under load is the open-circuit voltage less R·I.
    assert sea.voltage_v == pytest.approx(16.8 - INTERNAL_RESISTANCE_OHM * sea.current_a)


# --- ArduPilot's thrust compensation ----------------------------------------------------------


def autopilot(**params: float) -> Autopilot:
    store = ParamStore()
    for name, value in params.items():
        store.set(name, value)
    return Autopilot(store, AF, physics_dt_s=DT_S, outer_dt_s=0.02)


def settled_gain(ap: Autopilot, battery: BatteryState, density_ratio: float) -> float:
    ap.battery = battery
    ap.air_density_ratio = density_ratio
    for _ in range(500):  # 10 s: the 0.5 Hz filter has long settled
        gain = ap.compensation_gain()
    return gain


@pytest.mark.parametrize("resting_v", [16.8, 15.5, 14.0])
@pytest.mark.parametrize("ratio", [1.0, 0.7733, 0.6])
def test_compensation_gain_is_one_over_voltage_squared_and_density(
    resting_v: float, ratio: float
) -> None:
    """``Thrust_Linearization::get_compensation_gain``: 1 / lift_max / ρ-ratio, lift_max the
    resting voltage's fraction of MOT_BAT_VOLT_MAX squared (this mixer outputs thrust)."""
    current = 20.0
    battery = BatteryState(0.0, current, resting_v - INTERNAL_RESISTANCE_OHM * current)
    gain = settled_gain(autopilot(), battery, ratio)
    assert gain == pytest.approx(1.0 / ((resting_v / 16.8) ** 2 * ratio), rel=1e-6)


@pytest.mark.parametrize(
    ("ratio", "used"),
    [(1.6, 1.0), (1.4, 1.25), (1.1, 1.1), (0.6, 0.6), (0.4, 0.5), (0.25, 1.0)],
)
def test_compensation_density_ratio_is_constrained_as_ardupilots(ratio: float, used: float) -> None:
    """Constrained to 0.5..1.25, and ignored outside 0.3..1.5 (a broken barometer)."""
    assert settled_gain(autopilot(), BatteryState(), ratio) == pytest.approx(1.0 / used)


@pytest.mark.parametrize(
    ("params", "resting_v", "gain"),
    [
        ({}, 12.0, (16.8 / 13.2) ** 2),  # below MOT_BAT_VOLT_MIN: held at it
        ({"MOT_BAT_VOLT_MIN": 8.0}, 9.0, (1 / 0.6) ** 2),  # MIN raised to 0.6 × MAX
        ({"MOT_BAT_VOLT_MAX": 0.0}, 14.0, 1.0),  # 0: no voltage compensation
        ({"MOT_BAT_VOLT_MIN": 17.0}, 14.0, 1.0),  # MIN ≥ MAX: none either
        ({}, 3.0, 1.0),  # under a quarter of MIN: no sensible reading, none
        ({}, 17.5, 1.0),  # above MAX: held at it
    ],
)
def test_compensation_voltage_is_constrained_as_ardupilots(
    params: dict[str, float], resting_v: float, gain: float
) -> None:
    battery = BatteryState(0.0, 0.0, resting_v)
    assert settled_gain(autopilot(**params), battery, 1.0) == pytest.approx(gain, rel=1e-6)


def test_compensation_voltage_is_filtered_at_half_a_hertz() -> None:
    """A step of the resting voltage reaches the gain through a 0.5 Hz first-order filter
    (AP_MOTORS_BATT_VOLT_FILT_HZ): 63 % of the way after one time constant, 0.32 s."""
    ap = autopilot()
    settled_gain(ap, BatteryState(), 1.0)
    ap.battery = BatteryState(0.0, 0.0, 14.0)
    tau_s = 1.0 / (2.0 * math.pi * 0.5)
    steps = round(tau_s / 0.02)
    for _ in range(steps):
        gain = ap.compensation_gain()
    fraction = 1.0 / math.sqrt(gain)  # the filtered v
    progress = (1.0 - fraction) / (1.0 - 14.0 / 16.8)
    assert progress == pytest.approx(1.0 - math.exp(-steps * 0.02 / tau_s), abs=0.02)


# --- the reference held back while the lean angle limits ------------------------------------


BEFORE = Reference(0.0, 0.0, -10.0, 5.0, 1.0, 0.0, 2.0, 0.0, 0.0)
AFTER = ctl.advance_reference(BEFORE, 0.02)


def limited(limit=(3.0, 0.0), pos_err=(1.0, 0.0), vel_err=(0.5, 0.0)) -> PositionState:
    return PositionState(
        prev_en=vel_err[0],
        prev_ee=vel_err[1],
        limit_n=limit[0],
        limit_e=limit[1],
        pos_err_n=pos_err[0],
        pos_err_e=pos_err[1],
    )


def test_hold_back_passes_the_step_when_nothing_limits() -> None:
    assert ctl.hold_back_xy(BEFORE, AFTER, PositionState()) == AFTER


def test_hold_back_stops_the_reference_running_away_along_the_limit() -> None:
    """``update_pos_vel_accel_xy``: the step points along the limit, and so do the errors."""
    held = ctl.hold_back_xy(BEFORE, AFTER, limited())
    assert (held.pn, held.pe, held.vn, held.ve) == (BEFORE.pn, BEFORE.pe, BEFORE.vn, BEFORE.ve)
    assert (held.pd, held.vd) == (AFTER.pd, AFTER.vd)  # the vertical is not the lean's
    assert (held.an, held.ae, held.ad) == (AFTER.an, AFTER.ae, AFTER.ad)


@pytest.mark.parametrize(
    ("state", "pos_held", "vel_held"),
    [
        (limited(pos_err=(-1.0, 0.0)), False, True),  # the vehicle is ahead: position moves
        (limited(vel_err=(-0.5, 0.0)), True, False),  # faster than wanted: velocity changes
        (limited(limit=(0.0, 3.0)), False, False),  # limited across the step: both move
        (limited(limit=(-3.0, 0.0)), False, False),  # the step is against the limit
    ],
)
def test_hold_back_only_what_would_increase_the_error(
    state: PositionState, pos_held: bool, vel_held: bool
) -> None:
    held = ctl.hold_back_xy(BEFORE, AFTER, state)
    assert (held.pn, held.pe) == ((BEFORE.pn, BEFORE.pe) if pos_held else (AFTER.pn, AFTER.pe))
    assert (held.vn, held.ve) == ((BEFORE.vn, BEFORE.ve) if vel_held else (AFTER.vn, AFTER.ve))


def test_hold_back_lets_a_reference_moving_against_the_limit_slow_down() -> None:
    """``update_vel_accel_xy``'s last condition: a reference velocity pointing against the
    limit may still change along it (the vehicle is being turned round)."""
    before = BEFORE._replace(vn=-2.0)
    after = ctl.advance_reference(before, 0.02)
    held = ctl.hold_back_xy(before, after, limited())
    assert (held.vn, held.ve) == (after.vn, after.ve)
