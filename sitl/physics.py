"""Rigid-body quadrotor dynamics, advanced one fixed step at a time.

``step`` is a pure function of (state, motor commands, wind, ground, battery voltage, dt,
airframe, home altitude): it reads no clock and keeps no state. Its forces are gravity, the
rotors' thrust (falling with the air's density and the pack's voltage), the body's quadratic
drag and the rotors' momentum drag, as ArduPilot's SITL has them; the models, their sources
and their parameters are described once, in ``sitl.airframe``. It is written with scalar
floats rather than numpy arrays because it runs at the physics rate (400 Hz) for every
simulated second: with 3-element arrays one step costs about 35 µs, with floats a few µs (see
benchmarks/).

Frames: position and velocity in local NED (metres from home, m/s); attitude as the unit
quaternion rotating body FRD vectors into NED; angular rates in body FRD (rad/s).

``sitl/_kernel.c`` transcribes ``make_step``'s step operation for operation (the vehicle runs
it where it is built): a change here is a change there, or tests/sitl/test_kernel.py fails.
"""

import math
from collections.abc import Callable
from typing import NamedTuple

from sitl.airframe import (
    EARTH_RADIUS_M,
    GRAVITY_M_S2,
    ISA_DENSITY_EXPONENT,
    ISA_LAPSE_PER_M,
    SEA_LEVEL_DENSITY_KG_M3,
    TROPOPAUSE_M,
    Airframe,
    air_density_kg_m3,
)


class RigidBodyState(NamedTuple):
    """The vehicle's physical state (immutable; a tuple for speed in the hot loop)."""

    pos_n_m: float
    pos_e_m: float
    pos_d_m: float
    vel_n_m_s: float
    vel_e_m_s: float
    vel_d_m_s: float
    qw: float
    """Attitude quaternion body→NED, scalar first."""
    qx: float
    qy: float
    qz: float
    rate_p_rad_s: float
    """Body roll rate (about forward)."""
    rate_q_rad_s: float
    """Body pitch rate (about right)."""
    rate_r_rad_s: float
    """Body yaw rate (about down)."""
    rotor1: float
    """Rotor speeds as fractions of full speed (thrust = full thrust × speed²)."""
    rotor2: float
    rotor3: float
    rotor4: float

    @classmethod
    def at_rest(
        cls, pos_ned_m: tuple[float, float, float], yaw_rad: float = 0.0
    ) -> "RigidBodyState":
        """Level, motionless, motors stopped."""
        h = 0.5 * yaw_rad
        n, e, d = pos_ned_m
        return cls(
            n, e, d, 0.0, 0.0, 0.0, math.cos(h), 0.0, 0.0, math.sin(h), 0.0, 0.0, 0.0, 0, 0, 0, 0
        )

    @property
    def pos_ned_m(self) -> tuple[float, float, float]:
        return self.pos_n_m, self.pos_e_m, self.pos_d_m

    @property
    def vel_ned_m_s(self) -> tuple[float, float, float]:
        return self.vel_n_m_s, self.vel_e_m_s, self.vel_d_m_s

    @property
    def quat(self) -> tuple[float, float, float, float]:
        return self.qw, self.qx, self.qy, self.qz

    @property
    def rates_body_rad_s(self) -> tuple[float, float, float]:
        return self.rate_p_rad_s, self.rate_q_rad_s, self.rate_r_rad_s

    def thrusts_n(
        self, airframe: Airframe, scale: float = 1.0
    ) -> tuple[float, float, float, float]:
        """Each rotor's thrust; ``scale`` is ``Airframe.thrust_scale`` (density, voltage)."""
        t = airframe.thrust_max_n * scale
        return (
            t * self.rotor1 * self.rotor1,
            t * self.rotor2 * self.rotor2,
            t * self.rotor3 * self.rotor3,
            t * self.rotor4 * self.rotor4,
        )


StepFn = Callable[..., RigidBodyState]
"""``step(state, motor_cmd, wind_ned_m_s, ground_down_m, battery_v=voltage_max_v)``."""


class StepConstants(NamedTuple):
    """What ``make_step``'s step function computes with, derived once from the airframe.

    The same numbers, in this order, are what ``sitl._kernel`` (the compiled loop) is given.
    """

    alpha: float
    """The rotors' first-order lag per step: 1 - exp(-dt / motor_tau)."""
    tmax_rho: float
    """One rotor's full thrust per unit of air density."""
    inv_vmax2: float
    vfull: float
    k: float
    """Roll and pitch torque per newton of a rotor's thrust (the X frame's lever arm)."""
    km: float
    m: float
    half_cda: float
    k_mom: float
    ixx: float
    iyy: float
    izz: float
    weight: float
    dt_m: float
    g_dt: float
    r_e: float
    h_top: float
    lapse: float
    rho0: float
    n_rho: float
    home_alt_m: float
    dt_s: float


def step_constants(af: Airframe, dt_s: float, home_alt_m: float = 0.0) -> StepConstants:
    """The airframe's constants as the step function uses them."""
    # Torques of the X frame: rotor i at body (x_i, y_i) lifts with T_i, so tau_x = -sum y_i T_i
    # and tau_y = sum x_i T_i; counter-clockwise rotors (1, 2) react with a clockwise (+yaw) torque.
    # Momentum drag of rotor r: mdrag·√(ρ·A/4)·√T_r, and √T_r = ω_r·√(thrust at full speed).
    # The 1976 atmosphere is airframe.air_density_kg_m3's: the troposphere inlined in the step,
    # the function called above it.
    return StepConstants(
        alpha=1.0 - math.exp(-dt_s / af.motor_tau_s),
        tmax_rho=af.thrust_max_n / SEA_LEVEL_DENSITY_KG_M3,
        inv_vmax2=1.0 / (af.voltage_max_v * af.voltage_max_v),
        vfull=af.voltage_max_v,
        k=af.arm_m * math.sqrt(0.5),
        km=af.torque_per_thrust_m,
        m=af.mass_kg,
        half_cda=0.5 * af.drag_area_m2,
        k_mom=af.momentum_drag_coef * math.sqrt(0.25 * af.rotor_disc_area_m2),
        ixx=af.ixx_kg_m2,
        iyy=af.iyy_kg_m2,
        izz=af.izz_kg_m2,
        weight=af.weight_n,
        dt_m=dt_s / af.mass_kg,
        g_dt=GRAVITY_M_S2 * dt_s,
        r_e=EARTH_RADIUS_M,
        h_top=TROPOPAUSE_M,
        lapse=ISA_LAPSE_PER_M,
        rho0=SEA_LEVEL_DENSITY_KG_M3,
        n_rho=ISA_DENSITY_EXPONENT,
        home_alt_m=home_alt_m,
        dt_s=dt_s,
    )


def make_step(af: Airframe, dt_s: float, home_alt_m: float = 0.0) -> StepFn:
    """The pure step function ``(state, motor_cmd, wind_ned_m_s, ground_down_m, battery_v)``.

    The airframe's constants are bound once, as locals of a closure, because attribute look-ups
    and keyword arguments would cost more than the physics itself at 400 Hz.

    ``motor_cmd`` are the four motors' thrust fractions in [0, 1]; each rotor follows the
    speed that gives that thrust with a first-order lag. ``wind_ned_m_s`` is the air's velocity.
    ``ground_down_m`` is the NED down coordinate of the terrain under the vehicle: the vehicle
    rests on it and cannot sink. ``battery_v`` is the pack's voltage under load (default: the
    full pack's). ``home_alt_m`` is the altitude AMSL of the NED origin: the air's density at
    the vehicle comes from it. Thrust, density and drag are the models described in
    ``sitl.airframe``. Integration: semi-implicit Euler, exact rotation increment.
    """
    (
        alpha,
        tmax_rho,
        inv_vmax2,
        vfull,
        k,
        km,
        _m,
        half_cda,
        k_mom,
        ixx,
        iyy,
        izz,
        weight,
        dt_m,
        g_dt,
        r_e,
        h_top,
        lapse,
        rho0,
        n_rho,
        home_alt_m,
        dt_s,
    ) = step_constants(af, dt_s, home_alt_m)
    density_above = air_density_kg_m3
    sqrt, cos, sin, atan2 = math.sqrt, math.cos, math.sin, math.atan2
    new = tuple.__new__
    cls = RigidBodyState

    def step(
        s: RigidBodyState,
        motor_cmd: tuple[float, float, float, float],
        wind_ned_m_s: tuple[float, float, float],
        ground_down_m: float,
        battery_v: float = vfull,
    ) -> RigidBodyState:
        (n, e, d, vn, ve, vd, qw, qx, qy, qz, p, q, r, w1, w2, w3, w4) = s
        u1, u2, u3, u4 = motor_cmd
        # Commands outside [0, 1] saturate (conditionals: min/max calls cost more here).
        w1 += ((sqrt(u1) if u1 < 1.0 else 1.0) if u1 > 0.0 else 0.0) * alpha - w1 * alpha
        w2 += ((sqrt(u2) if u2 < 1.0 else 1.0) if u2 > 0.0 else 0.0) * alpha - w2 * alpha
        w3 += ((sqrt(u3) if u3 < 1.0 else 1.0) if u3 > 0.0 else 0.0) * alpha - w3 * alpha
        w4 += ((sqrt(u4) if u4 < 1.0 else 1.0) if u4 > 0.0 else 0.0) * alpha - w4 * alpha
        alt = home_alt_m - d
        h = r_e * alt / (r_e + alt)  # geopotential
        rho = rho0 * (1.0 - lapse * h) ** n_rho if h < h_top else density_above(alt)
        tfull = tmax_rho * rho * battery_v * battery_v * inv_vmax2  # one rotor at full speed
        t1 = tfull * w1 * w1
        t2 = tfull * w2 * w2
        t3 = tfull * w3 * w3
        t4 = tfull * w4 * w4
        thrust = t1 + t2 + t3 + t4

        # Translation: thrust along body -z, drag against the air, gravity. The body axes in
        # NED are the rotation matrix's columns (x: r00 r10 r20, y: r01 r11 r21, z: zx zy zz).
        tx, ty, tz = qx + qx, qy + qy, qz + qz
        xx, yy, zz2 = qx * tx, qy * ty, qz * tz
        xy, xz, yz = qx * ty, qx * tz, qy * tz
        wx, wy, wz = qw * tx, qw * ty, qw * tz
        r00, r10, r20 = 1.0 - yy - zz2, xy + wz, xz - wy
        r01, r11, r21 = xy - wz, 1.0 - xx - zz2, yz + wx
        zx, zy, zz = xz + wy, yz - wx, 1.0 - xx - yy
        wn, we, wd = wind_ned_m_s
        an, ae, ad = vn - wn, ve - we, vd - wd  # air-relative velocity, NED
        bx = r00 * an + r10 * ae + r20 * ad  # ... in body axes
        by = r01 * an + r11 * ae + r21 * ad
        bz = zx * an + zy * ae + zz * ad
        cd = half_cda * rho
        fx = -cd * bx * (bx if bx > 0.0 else -bx)
        fy = -cd * by * (by if by > 0.0 else -by)
        fz = -cd * bz * (bz if bz > 0.0 else -bz) - thrust
        mom = k_mom * sqrt(rho * tfull) * (w1 + w2 + w3 + w4)  # isotropic: N per m/s
        vn += (r00 * fx + r01 * fy + zx * fz - mom * an) * dt_m
        ve += (r10 * fx + r11 * fy + zy * fz - mom * ae) * dt_m
        vd += (r20 * fx + r21 * fy + zz * fz - mom * ad) * dt_m + g_dt
        n += vn * dt_s
        e += ve * dt_s
        d += vd * dt_s

        # Rotation: Euler's equations for a diagonal inertia, then the exact quaternion step.
        tau_x = k * (-t1 + t2 + t3 - t4)
        tau_y = k * (t1 - t2 + t3 - t4)
        tau_z = km * (t1 + t2 - t3 - t4)
        p += (tau_x - (izz - iyy) * q * r) / ixx * dt_s
        q += (tau_y - (ixx - izz) * p * r) / iyy * dt_s
        r += (tau_z - (iyy - ixx) * p * q) / izz * dt_s
        rate = sqrt(p * p + q * q + r * r)
        if rate > 1e-12:
            half = 0.5 * rate * dt_s
            c = cos(half)
            sk = sin(half) / rate
            dx, dy, dz = p * sk, q * sk, r * sk
            qw, qx, qy, qz = (
                qw * c - qx * dx - qy * dy - qz * dz,
                qw * dx + qx * c + qy * dz - qz * dy,
                qw * dy - qx * dz + qy * c + qz * dx,
                qw * dz + qx * dy - qy * dx + qz * c,
            )
            inv = 1.0 / sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw, qx, qy, qz = qw * inv, qx * inv, qy * inv, qz * inv

        # Ground contact: the terrain stops the vehicle; resting on it (thrust below weight)
        # the skids hold it level and still.
        if d >= ground_down_m:
            d = ground_down_m
            vd = min(vd, 0.0)
            if thrust < weight * zz:
                vn = ve = vd = 0.0
                p = q = r = 0.0
                yaw = atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
                qw, qx, qy, qz = cos(0.5 * yaw), 0.0, 0.0, sin(0.5 * yaw)
        return new(cls, (n, e, d, vn, ve, vd, qw, qx, qy, qz, p, q, r, w1, w2, w3, w4))

    return step


def specific_force_ned(
    s: RigidBodyState,
    wind_ned_m_s: tuple[float, float, float],
    af: Airframe,
    home_alt_m: float = 0.0,
    battery_v: float | None = None,
) -> tuple[float, float, float]:
    """Non-gravitational acceleration (what an accelerometer measures), NED, m/s²: the same
    forces as ``make_step``'s, written plainly."""
    alt = home_alt_m - s.pos_d_m
    volts = af.voltage_max_v if battery_v is None else battery_v
    rho = air_density_kg_m3(alt)
    t1, t2, t3, t4 = s.thrusts_n(af, af.thrust_scale(alt, volts))
    qw, qx, qy, qz = s.quat
    # Body axes in NED (columns of the rotation matrix).
    x = (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy))
    y = (2 * (qx * qy - qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz + qw * qx))
    z = (2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy))
    air = tuple(v - w for v, w in zip(s.vel_ned_m_s, wind_ned_m_s, strict=True))
    body = [sum(a * b for a, b in zip(axis, air, strict=True)) for axis in (x, y, z)]
    f_body = [-0.5 * rho * af.drag_area_m2 * v * abs(v) for v in body]
    f_body[2] -= t1 + t2 + t3 + t4
    rotor_area = 0.25 * af.rotor_disc_area_m2
    mom = sum(af.momentum_drag_coef * math.sqrt(rho * rotor_area * t) for t in (t1, t2, t3, t4))
    m = af.mass_kg
    return (
        (x[0] * f_body[0] + y[0] * f_body[1] + z[0] * f_body[2] - mom * air[0]) / m,
        (x[1] * f_body[0] + y[1] * f_body[1] + z[1] * f_body[2] - mom * air[1]) / m,
        (x[2] * f_body[0] + y[2] * f_body[1] + z[2] * f_body[2] - mom * air[2]) / m,
    )
