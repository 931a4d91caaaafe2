"""Rigid-body quadrotor dynamics, advanced one fixed step at a time.

``step`` is a pure function of (state, motor commands, wind, ground, dt, airframe): it reads no
clock and keeps no state. It is written with scalar floats rather than numpy arrays because
it runs at the physics rate (400 Hz) for every simulated second: with 3-element arrays one
step costs about 35 µs, with floats a few µs (see benchmarks/).

Frames: position and velocity in local NED (metres from home, m/s); attitude as the unit
quaternion rotating body FRD vectors into NED; angular rates in body FRD (rad/s).
"""

import math
from collections.abc import Callable
from typing import NamedTuple

from sitl.airframe import GRAVITY_M_S2, Airframe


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

    def thrusts_n(self, airframe: Airframe) -> tuple[float, float, float, float]:
        t = airframe.thrust_max_n
        return (
            t * self.rotor1 * self.rotor1,
            t * self.rotor2 * self.rotor2,
            t * self.rotor3 * self.rotor3,
            t * self.rotor4 * self.rotor4,
        )


StepFn = Callable[
    [RigidBodyState, tuple[float, float, float, float], tuple[float, float, float], float],
    RigidBodyState,
]


def make_step(af: Airframe, dt_s: float) -> StepFn:
    """The pure step function ``(state, motor_cmd, wind_ned_m_s, ground_down_m) -> state``.

    The airframe's constants are bound once, as locals of a closure, because attribute look-ups
    and keyword arguments would cost more than the physics itself at 400 Hz.

    ``motor_cmd`` are the four motors' thrust fractions in [0, 1]; each rotor follows the
    speed that gives that thrust with a first-order lag. ``wind_ned_m_s`` is the air's velocity.
    ``ground_down_m`` is the NED down coordinate of the terrain under the vehicle: the vehicle
    rests on it and cannot sink. Integration: semi-implicit Euler, exact rotation increment.
    """
    alpha = 1.0 - math.exp(-dt_s / af.motor_tau_s)
    tmax = af.thrust_max_n
    # Torques of the X frame: rotor i at body (x_i, y_i) lifts with T_i, so tau_x = -sum y_i T_i
    # and tau_y = sum x_i T_i; counter-clockwise rotors (1, 2) react with a clockwise (+yaw) torque.
    k = af.arm_m * math.sqrt(0.5)
    km = af.torque_per_thrust_m
    m = af.mass_kg
    cxy, cz = af.drag_xy_n_s_m, af.drag_z_n_s_m
    ixx, iyy, izz = af.ixx_kg_m2, af.iyy_kg_m2, af.izz_kg_m2
    weight = af.weight_n
    g = GRAVITY_M_S2
    sqrt, cos, sin, atan2 = math.sqrt, math.cos, math.sin, math.atan2
    new = tuple.__new__
    cls = RigidBodyState

    def step(
        s: RigidBodyState,
        motor_cmd: tuple[float, float, float, float],
        wind_ned_m_s: tuple[float, float, float],
        ground_down_m: float,
    ) -> RigidBodyState:
        (n, e, d, vn, ve, vd, qw, qx, qy, qz, p, q, r, w1, w2, w3, w4) = s
        u1, u2, u3, u4 = motor_cmd
        # Commands outside [0, 1] saturate (conditionals: min/max calls cost more here).
        w1 += ((sqrt(u1) if u1 < 1.0 else 1.0) if u1 > 0.0 else 0.0) * alpha - w1 * alpha
        w2 += ((sqrt(u2) if u2 < 1.0 else 1.0) if u2 > 0.0 else 0.0) * alpha - w2 * alpha
        w3 += ((sqrt(u3) if u3 < 1.0 else 1.0) if u3 > 0.0 else 0.0) * alpha - w3 * alpha
        w4 += ((sqrt(u4) if u4 < 1.0 else 1.0) if u4 > 0.0 else 0.0) * alpha - w4 * alpha
        t1 = tmax * w1 * w1
        t2 = tmax * w2 * w2
        t3 = tmax * w3 * w3
        t4 = tmax * w4 * w4
        thrust = t1 + t2 + t3 + t4

        # Translation: thrust along body -z, linear drag against the air, gravity.
        zx = 2.0 * (qx * qz + qw * qy)
        zy = 2.0 * (qy * qz - qw * qx)
        zz = 1.0 - 2.0 * (qx * qx + qy * qy)
        wn, we, wd = wind_ned_m_s
        vn += (-thrust * zx - cxy * (vn - wn)) / m * dt_s
        ve += (-thrust * zy - cxy * (ve - we)) / m * dt_s
        vd += ((-thrust * zz - cz * (vd - wd)) / m + g) * dt_s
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
    s: RigidBodyState, wind_ned_m_s: tuple[float, float, float], af: Airframe
) -> tuple[float, float, float]:
    """Non-gravitational acceleration (what an accelerometer measures), NED, m/s²."""
    t1, t2, t3, t4 = s.thrusts_n(af)
    thrust = t1 + t2 + t3 + t4
    qw, qx, qy, qz = s.quat
    zx = 2.0 * (qx * qz + qw * qy)
    zy = 2.0 * (qy * qz - qw * qx)
    zz = 1.0 - 2.0 * (qx * qx + qy * qy)
    m = af.mass_kg
    wn, we, wd = wind_ned_m_s
    return (
        (-thrust * zx - af.drag_xy_n_s_m * (s.vel_n_m_s - wn)) / m,
        (-thrust * zy - af.drag_xy_n_s_m * (s.vel_e_m_s - we)) / m,
        (-thrust * zz - af.drag_z_n_s_m * (s.vel_d_m_s - wd)) / m,
    )
