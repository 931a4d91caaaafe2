"""The cascaded flight controller as pure functions: shaping → position → attitude → rate.

Every function takes its state explicitly and returns the new one; nothing here reads a clock.
The cascade runs at two rates: the outer loops (reference shaping, position and velocity
control, thrust-vector to attitude) at the autopilot rate (100 Hz), the inner loops (attitude
and body-rate control, the mixer) at the physics rate (400 Hz), as on a real flight controller.

Frames: references and estimates in local NED; rates and mixer outputs in body FRD.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from sitl.airframe import GRAVITY_M_S2, Airframe
from sitl.physics import RigidBodyState


class Reference(NamedTuple):
    """The kinematic reference the position controller tracks (NED: m, m/s, m/s²)."""

    pn: float
    pe: float
    pd: float
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    an: float = 0.0
    ae: float = 0.0
    ad: float = 0.0

    @property
    def pos_ned_m(self) -> tuple[float, float, float]:
        return self.pn, self.pe, self.pd

    @property
    def vel_ned_m_s(self) -> tuple[float, float, float]:
        return self.vn, self.ve, self.vd

    @property
    def acc_ned_m_s2(self) -> tuple[float, float, float]:
        return self.an, self.ae, self.ad

    def at_rest(self) -> "Reference":
        return Reference(self.pn, self.pe, self.pd)


@dataclass(frozen=True)
class MotionLimits:
    """Limits of shaped motion (SI): horizontal norm, vertical up/down separately."""

    speed_xy_m_s: float
    speed_up_m_s: float
    speed_down_m_s: float
    accel_xy_m_s2: float
    accel_z_m_s2: float
    jerk_xy_m_s3: float
    jerk_z_m_s3: float


def sqrt_controller(error: float, p: float, accel_max: float) -> float:
    """ArduPilot's square-root controller: linear near zero, constant deceleration far away.

    Returns the velocity that brings ``error`` to zero while never needing more than
    ``accel_max`` to stop.
    """
    if accel_max <= 0.0 or p <= 0.0:
        return error * p
    linear = accel_max / (p * p)
    if abs(error) <= linear:
        return error * p
    return math.copysign(math.sqrt(2.0 * accel_max * (abs(error) - 0.5 * linear)), error)


def _approach(value: float, target: float, max_step: float) -> float:
    if target > value + max_step:
        return value + max_step
    if target < value - max_step:
        return value - max_step
    return target


def stopping_distance(speed: float, p: float, accel_max: float) -> float:
    """How far the square-root controller takes to stop from ``speed`` (AP_Math's
    ``stopping_distance``: the inverse of :func:`sqrt_controller`)."""
    if accel_max <= 0.0 or p <= 0.0:
        return 0.0
    if speed < accel_max / p:
        return speed / p
    return 0.5 * accel_max / (p * p) + speed * speed / (2.0 * accel_max)


def stopping_point(
    ref: Reference, limits: MotionLimits, pos_p: float
) -> tuple[float, float, float]:
    """Where the reference would come to rest (AC_PosControl ``get_stopping_point_xy``/``_z``)."""
    speed = math.hypot(ref.vn, ref.ve)
    n, e = ref.pn, ref.pe
    if speed > 1e-6:
        k = stopping_distance(speed, pos_p, limits.accel_xy_m_s2) / speed
        n, e = n + ref.vn * k, e + ref.ve * k
    d = ref.pd + math.copysign(stopping_distance(abs(ref.vd), pos_p, limits.accel_z_m_s2), ref.vd)
    return n, e, d


def shape_reference(
    ref: Reference,
    pos_target_ned: tuple[float, float, float] | None,
    vel_target_ned: tuple[float, float, float],
    limits: MotionLimits,
    pos_p: float,
    dt_s: float,
) -> Reference:
    """Move the reference one step toward a target, within speed, acceleration and jerk.

    With a position target the reference flies to it and stops there (``vel_target_ned`` is
    added as feed-forward); without one it reaches ``vel_target_ned`` and keeps it. This is the
    kinematic shaping ArduCopter applies to position-only and velocity-only GUIDED targets.
    """
    pn, pe, pd, vn, ve, vd, an, ae, ad = ref
    vtn, vte, vtd = vel_target_ned
    amax_xy, amax_z = limits.accel_xy_m_s2, limits.accel_z_m_s2
    # Decelerate with some margin below the limit: the jerk limit delays the braking onset.
    if pos_target_ned is not None:
        en, ee = pos_target_ned[0] - pn, pos_target_ned[1] - pe
        dist = math.hypot(en, ee)
        if dist > 1e-9:
            speed = sqrt_controller(dist, pos_p, 0.7 * amax_xy) / dist
            vtn += en * speed
            vte += ee * speed
        vtd += sqrt_controller(pos_target_ned[2] - pd, pos_p, 0.7 * amax_z)
    speed_xy = math.hypot(vtn, vte)
    if speed_xy > limits.speed_xy_m_s:
        k = limits.speed_xy_m_s / speed_xy
        vtn, vte = vtn * k, vte * k
    vtd = min(max(vtd, -limits.speed_up_m_s), limits.speed_down_m_s)

    # Acceleration toward the wanted velocity, then jerk-limited.
    kv_xy = limits.jerk_xy_m_s3 / amax_xy
    kv_z = limits.jerk_z_m_s3 / amax_z
    wan, wae = (vtn - vn) * kv_xy, (vte - ve) * kv_xy
    acc_xy = math.hypot(wan, wae)
    if acc_xy > amax_xy:
        k = amax_xy / acc_xy
        wan, wae = wan * k, wae * k
    wad = min(max((vtd - vd) * kv_z, -amax_z), amax_z)
    step_xy = limits.jerk_xy_m_s3 * dt_s
    an = _approach(an, wan, step_xy)
    ae = _approach(ae, wae, step_xy)
    ad = _approach(ad, wad, limits.jerk_z_m_s3 * dt_s)
    vn += an * dt_s
    ve += ae * dt_s
    vd += ad * dt_s
    return Reference(pn + vn * dt_s, pe + ve * dt_s, pd + vd * dt_s, vn, ve, vd, an, ae, ad)


def advance_reference(ref: Reference, dt_s: float) -> Reference:
    """Propagate a full-state reference (position, velocity, acceleration targets) by dt."""
    pn, pe, pd, vn, ve, vd, an, ae, ad = ref
    h = 0.5 * dt_s * dt_s
    return Reference(
        pn + vn * dt_s + an * h,
        pe + ve * dt_s + ae * h,
        pd + vd * dt_s + ad * h,
        vn + an * dt_s,
        ve + ae * dt_s,
        vd + ad * dt_s,
        an,
        ae,
        ad,
    )


def _sqrt_vec(x: float, y: float, p: float, second_ord_lim: float) -> tuple[float, float]:
    """The square-root controller of a 2-D error, along it."""
    n = math.hypot(x, y)
    if n <= 1e-12:
        return 0.0, 0.0
    k = sqrt_controller(n, p, second_ord_lim) / n
    return x * k, y * k


def _limit_length(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > limit > 0.0:
        return x * limit / n, y * limit / n
    return x, y


def shape_to_input(
    ref: Reference, target: Reference, limits: MotionLimits, dt_s: float
) -> Reference:
    """Move the reference one step toward a moving position-velocity-acceleration input.

    ArduCopter 4.6's ``AC_PosControl::input_pos_vel_accel_xy`` / ``_z`` for GUIDED's PVA
    targets (``shape_pos_vel_accel`` and ``shape_vel_accel`` of AP_Math/control.cpp): the
    reference is not overwritten by the input but chases it. A velocity correction, the
    square-root controller of the position error (gain PSC_JERK / 2·WPNAV_ACCEL, deceleration
    WPNAV_ACCEL / 2), within WPNAV_SPEED (WPNAV_SPEED_UP / _DN vertically), is added to the
    input's velocity; the acceleration that reaches it, the square-root controller of the
    velocity error within WPNAV_ACCEL(_Z), to the input's acceleration; and the acceleration
    changes no faster than PSC_JERK_XY(_Z). An input that moves as the reference does is
    followed exactly; a target kilometres away is flown to at WPNAV_SPEED, the reference never
    jumping. ``target`` is the input already propagated to this step.
    """
    pn, pe, pd, vn, ve, vd, an, ae, ad = ref
    # The errors at the input's time: the reference carried on as it was moving.
    free = advance_reference(ref, dt_s)
    a_max, j_max = limits.accel_xy_m_s2, limits.jerk_xy_m_s3
    cn, ce = _sqrt_vec(target.pn - free.pn, target.pe - free.pe, 0.5 * j_max / a_max, 0.5 * a_max)
    cn, ce = _limit_length(cn, ce, limits.speed_xy_m_s)
    wn, we = _sqrt_vec(target.vn + cn - free.vn, target.ve + ce - free.ve, j_max / a_max, j_max)
    wn, we = _limit_length(wn, we, a_max)
    dan, dae = _limit_length(wn + target.an - an, we + target.ae - ae, j_max * dt_s)
    an, ae = an + dan, ae + dae
    az_max, jz_max = limits.accel_z_m_s2, limits.jerk_z_m_s3
    cd = sqrt_controller(target.pd - free.pd, 0.5 * jz_max / az_max, 0.5 * az_max)
    cd = min(max(cd, -limits.speed_up_m_s), limits.speed_down_m_s)
    wd = sqrt_controller(target.vd + cd - free.vd, jz_max / az_max, jz_max)
    wd = min(max(wd, -az_max), az_max)
    ad = _approach(ad, wd + target.ad, jz_max * dt_s)
    return advance_reference(Reference(pn, pe, pd, vn, ve, vd, an, ae, ad), dt_s)


@dataclass(frozen=True)
class PositionGains:
    pos_xy_p: float
    vel_xy_p: float
    vel_xy_i: float
    vel_xy_d: float
    vel_xy_imax: float
    pos_z_p: float
    vel_z_p: float
    vel_z_i: float
    angle_max_rad: float
    vel_xy_filt_e_hz: float = 0.0
    """AC_PID_2D's input filter on the velocity error (PSC_VELXY_FLTE; 0: none)."""
    vel_xy_filt_d_hz: float = 0.0
    """AC_PID_2D's filter on the error's derivative (PSC_VELXY_FLTD; 0: none)."""


class PositionState(NamedTuple):
    """Integrators and the previous velocity error (for the D term) of the position loop."""

    i_n: float = 0.0
    i_e: float = 0.0
    i_d: float = 0.0
    prev_en: float = 0.0
    prev_ee: float = 0.0
    limit_n: float = 0.0
    """The horizontal acceleration asked for when the lean angle limited it (else zero):
    AC_PosControl's ``_limit_vector``, which holds the reference back (``hold_back_xy``)."""
    limit_e: float = 0.0
    pos_err_n: float = 0.0
    """The horizontal position error (reference − estimate) of the last step."""
    pos_err_e: float = 0.0
    d_n: float = 0.0
    """The velocity error's filtered derivative (AC_PID_2D's ``_derivative``)."""
    d_e: float = 0.0
    primed: bool = False
    """Whether the filters have a previous error (after a reset they start from the error)."""


def position_control(
    ref: Reference,
    pos_ned: tuple[float, float, float],
    vel_ned: tuple[float, float, float],
    state: PositionState,
    gains: PositionGains,
    dt_s: float,
    limits: MotionLimits | None = None,
) -> tuple[tuple[float, float, float], PositionState]:
    """Acceleration command (NED, m/s²) that tracks the reference, with feed-forward.

    Position error → velocity correction, velocity error → acceleration (PID); the
    reference's velocity and acceleration are fed forward. Horizontal acceleration is limited
    to the lean angle; the integrators stop winding up at their limits.

    With ``limits``, the horizontal correction is ArduPilot's (``AC_P_2D`` with the limits
    ``AC_PosControl`` sets from WPNAV_SPEED and WPNAV_ACCEL): the square-root controller of
    the error, no faster than the speed limit, and the vertical one no faster than the climb
    and descent limits. A reference far from the vehicle (a target kilometres away) is then
    flown to at WPNAV_SPEED, not at whatever speed the lean angle reaches. Within an error of
    WPNAV_ACCEL / P² (2.5 m at the defaults) the correction is the plain P term.
    """
    en_pos, ee_pos = ref.pn - pos_ned[0], ref.pe - pos_ned[1]
    cn, ce = gains.pos_xy_p * en_pos, gains.pos_xy_p * ee_pos
    cd = gains.pos_z_p * (ref.pd - pos_ned[2])
    if limits is not None:
        dist = math.hypot(en_pos, ee_pos)
        if dist > 1e-9:
            speed = sqrt_controller(dist, gains.pos_xy_p, limits.accel_xy_m_s2)
            speed = min(speed, limits.speed_xy_m_s)
            cn, ce = en_pos / dist * speed, ee_pos / dist * speed
        cd = min(max(cd, -limits.speed_up_m_s), limits.speed_down_m_s)
    vcn = ref.vn + cn
    vce = ref.ve + ce
    vcd = ref.vd + cd
    en, ee, ed = vcn - vel_ned[0], vce - vel_ned[1], vcd - vel_ned[2]
    dn = de = 0.0
    if state.primed:  # AC_PID_2D::update_all: P, I and D act on the filtered error
        ke, kd = (
            _lowpass_alpha(gains.vel_xy_filt_e_hz, dt_s),
            _lowpass_alpha(gains.vel_xy_filt_d_hz, dt_s),
        )
        en = state.prev_en + (en - state.prev_en) * ke
        ee = state.prev_ee + (ee - state.prev_ee) * ke
        dn = state.d_n + ((en - state.prev_en) / dt_s - state.d_n) * kd
        de = state.d_e + ((ee - state.prev_ee) / dt_s - state.d_e) * kd
    imax = gains.vel_xy_imax
    i_n = min(max(state.i_n + gains.vel_xy_i * en * dt_s, -imax), imax)
    i_e = min(max(state.i_e + gains.vel_xy_i * ee * dt_s, -imax), imax)
    i_d = min(max(state.i_d + gains.vel_z_i * ed * dt_s, -0.5 * GRAVITY_M_S2), 0.5 * GRAVITY_M_S2)
    acn = ref.an + gains.vel_xy_p * en + i_n + gains.vel_xy_d * dn
    ace = ref.ae + gains.vel_xy_p * ee + i_e + gains.vel_xy_d * de
    acd = ref.ad + gains.vel_z_p * ed + i_d
    # Keep enough thrust to hold altitude: vertical acceleration is limited to ±0.75 g here,
    # horizontal acceleration to what the lean angle allows at that thrust.
    acd = min(max(acd, -0.75 * GRAVITY_M_S2), 0.75 * GRAVITY_M_S2)
    a_xy = math.hypot(acn, ace)
    a_xy_max = (GRAVITY_M_S2 - acd) * math.tan(gains.angle_max_rad)
    limit_n = limit_e = 0.0
    if a_xy > a_xy_max:
        limit_n, limit_e = acn, ace
        k = a_xy_max / a_xy
        acn, ace = acn * k, ace * k
        # Anti-windup (AC_PID_2D's limit): an integrator does not grow while the lean angle
        # limits the output, or the vehicle overshoots the speed it was accelerating to.
        if math.hypot(i_n, i_e) > math.hypot(state.i_n, state.i_e):
            i_n, i_e = state.i_n, state.i_e
    state = PositionState(i_n, i_e, i_d, en, ee, limit_n, limit_e, en_pos, ee_pos, dn, de, True)
    return (acn, ace, acd), state


def _lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """ArduPilot's first-order low-pass coefficient (``calc_lowpass_alpha_dt``); 1: none."""
    if cutoff_hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (dt_s + rc)


def hold_back_xy(before: Reference, after: Reference, state: PositionState) -> Reference:
    """The reference's horizontal step from ``before`` to ``after``, without what would carry
    it further from a vehicle that the lean angle holds back.

    ArduPilot's ``update_pos_vel_accel_xy`` and ``update_vel_accel_xy`` (AP_Math/control.cpp),
    as AC_PosControl calls them with its ``_limit_vector`` (the acceleration asked for, where
    the lean angle limited it, else zero), the position controller's error and the velocity
    controller's error: while the limit is set, the position step is not taken if it points
    along the limit and the position error already does, and the velocity step is not taken
    if it points along the limit, the velocity error already does and the reference's
    velocity does not point against the limit. The reference then waits for the vehicle
    instead of running ahead of it (and the vehicle overshooting to catch it up).
    """
    ln, le = state.limit_n, state.limit_e
    if ln == 0.0 and le == 0.0:
        return after
    dpn, dpe = after.pn - before.pn, after.pe - before.pe
    if dpn * ln + dpe * le > 0.0 and state.pos_err_n * ln + state.pos_err_e * le > 0.0:
        dpn = dpe = 0.0
    dvn, dve = after.vn - before.vn, after.ve - before.ve
    if (
        dvn * ln + dve * le > 0.0
        and state.prev_en * ln + state.prev_ee * le > 0.0
        and before.vn * ln + before.ve * le >= 0.0
    ):
        dvn = dve = 0.0
    return after._replace(
        pn=before.pn + dpn, pe=before.pe + dpe, vn=before.vn + dvn, ve=before.ve + dve
    )


def thrust_vector_to_attitude(
    accel_cmd_ned: tuple[float, float, float], yaw_rad: float, mass_kg: float
) -> tuple[tuple[float, float, float, float], float]:
    """Attitude quaternion (body→NED) and total thrust (N) that produce an acceleration.

    The body z axis is pointed against the wanted specific force; the heading is ``yaw_rad``.
    """
    fx, fy, fz = accel_cmd_ned[0], accel_cmd_ned[1], accel_cmd_ned[2] - GRAVITY_M_S2
    f = math.sqrt(fx * fx + fy * fy + fz * fz)
    zx, zy, zz = -fx / f, -fy / f, -fz / f
    # Body y = z × heading, body x = y × z (the heading vector need not be perpendicular to z).
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx
    ny = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / ny, yy / ny, yz / ny
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx
    return quat_from_axes((xx, xy, xz), (yx, yy, yz), (zx, zy, zz)), mass_kg * f


def quat_from_axes(
    x: tuple[float, float, float], y: tuple[float, float, float], z: tuple[float, float, float]
) -> tuple[float, float, float, float]:
    """Quaternion of the rotation whose matrix has columns x, y, z (body axes in NED)."""
    m00, m10, m20 = x
    m01, m11, m21 = y
    m02, m12, m22 = z
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s


def quat_from_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX (yaw, pitch, roll) Euler angles in radians to a body→NED quaternion."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def thrust_axis(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """The body's down axis in NED (where the rotors push from) of a body→NED quaternion."""
    qw, qx, qy, qz = q
    return 2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy)


def euler_from_quat(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad, ZYX) of a body→NED quaternion."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass(frozen=True)
class AttitudeGains:
    ang_p: tuple[float, float, float]
    """Attitude P per body axis: rad/s of rate per rad of error."""
    rate_p: tuple[float, float, float]
    rate_i: tuple[float, float, float]
    rate_d: tuple[float, float, float]
    rate_imax: tuple[float, float, float]
    rate_max_rad_s: tuple[float, float, float]
    input_tc_s: float = 0.0
    """ATC_INPUT_TC: the time constant the attitude target is shaped with (0: not shaped,
    ArduCopter's ATC_RATE_FF_ENAB 0: the target is taken as it comes)."""
    accel_max_rad_s2: tuple[float, float] = (0.0, 0.0)
    """ATC_ACCEL_R/P_MAX: the shaped target's angular acceleration limit, roll and pitch."""


class AttitudeTarget(NamedTuple):
    """What the outer loops ask of the inner loops."""

    qw: float
    qx: float
    qy: float
    qz: float
    thrust_n: float
    yaw_rate_ff_rad_s: float = 0.0


class RateState(NamedTuple):
    """Rate-loop integrators and the previous measured rates (for D on measurement)."""

    i_p: float = 0.0
    i_q: float = 0.0
    i_r: float = 0.0
    prev_p: float = 0.0
    prev_q: float = 0.0
    prev_r: float = 0.0
    sw: float = 0.0
    """The shaped attitude target (AC_AttitudeControl's ``_attitude_target``), scalar first;
    all zero: not yet set (it starts from the vehicle's attitude)."""
    sx: float = 0.0
    sy: float = 0.0
    sz: float = 0.0
    wx: float = 0.0
    """The shaped target's angular velocity, body axes (``_ang_vel_target``): fed forward."""
    wy: float = 0.0


InnerLoop = Callable[
    [RigidBodyState, AttitudeTarget, RateState, bool],
    tuple[tuple[float, float, float, float], RateState],
]


class MotorCompensation:
    """The mixer's gain for the air's density and the pack's voltage: ArduPilot's
    ``Thrust_Linearization::get_compensation_gain``, which ``AP_MotorsMatrix`` multiplies
    into the roll, pitch, yaw and throttle thrusts before mixing them. The outer loop updates
    it (``Autopilot.update``), the inner loop reads it every tick."""

    __slots__ = ("gain",)

    def __init__(self) -> None:
        self.gain = 1.0


class InnerConstants(NamedTuple):
    """What the inner loop computes with, derived once from the gains (``inner_constants``).

    The same numbers, in this order, are what ``sitl._kernel`` (the compiled loop) is given.
    """

    kar: float
    """Attitude P: roll, pitch, yaw."""
    kap: float
    kay: float
    prr: float
    """Rate P, I, D and I limit, each roll, pitch, yaw."""
    prp: float
    pry: float
    irr: float
    irp: float
    iry: float
    drr: float
    drp: float
    dry: float
    imr: float
    imp: float
    imy: float
    mr: float
    """Rate limits, roll, pitch, yaw (rad/s)."""
    mp: float
    my: float
    thrust_scale: float
    rate_hz: float
    spin_min: float
    headroom: float
    shape_k: float
    """1 / ATC_INPUT_TC, 0 where the target is not shaped."""
    amr: float
    amp: float
    lin_r: float
    lin_p: float
    step_r: float
    step_p: float
    dt_s: float


def inner_constants(
    gains: AttitudeGains, af: Airframe, spin_min: float, dt_s: float
) -> InnerConstants:
    """The gains as the inner loop uses them."""
    tc = gains.input_tc_s
    shape_k = 1.0 / tc if tc > 0.0 else 0.0
    amr, amp = gains.accel_max_rad_s2
    amr = amr if amr > 0.0 else math.inf
    amp = amp if amp > 0.0 else math.inf
    return InnerConstants(
        *gains.ang_p,
        *gains.rate_p,
        *gains.rate_i,
        *gains.rate_d,
        *gains.rate_imax,
        *gains.rate_max_rad_s,
        thrust_scale=1.0 / (4.0 * af.thrust_max_n),
        rate_hz=1.0 / dt_s,
        spin_min=spin_min,
        headroom=1.0 - spin_min,
        shape_k=shape_k,
        amr=amr,
        amp=amp,
        # Where the shaping's square-root controller is linear (and, with shape_k·dt < 1, never
        # past the error in one step).
        lin_r=amr / (shape_k * shape_k) if shape_k > 0.0 else 0.0,
        lin_p=amp / (shape_k * shape_k) if shape_k > 0.0 else 0.0,
        step_r=amr * dt_s,
        step_p=amp * dt_s,
        dt_s=dt_s,
    )


def make_inner_loop(
    constants: InnerConstants, compensation: MotorCompensation | None = None
) -> InnerLoop:
    """The 400 Hz attitude → rate → mixer loop, with its gains bound once.

    Returns ``inner(state, target, rate_state, armed) -> (motor_cmd, rate_state)``. The
    attitude error is the quaternion rotating the current attitude onto the target, in body
    axes; rates follow it through PIDs whose outputs are the mixer's roll/pitch/yaw commands
    (1.0 = half of every rotor's full thrust differentially). The mixer keeps each motor in
    [spin_min, 1], giving up yaw first, then collective thrust, to keep roll and pitch.

    Thrust and the roll/pitch/yaw commands are in units of the rotors' rated thrust (sea
    level, full pack); ``compensation.gain`` scales them all to what the motors must be asked
    for in this air, on this pack, as ArduPilot's ``output_armed_stabilizing`` does.

    With ``gains.input_tc_s`` the target is first shaped as AC_AttitudeControl does with
    ATC_RATE_FF_ENAB (``input_thrust_vector_heading``, ``input_shaping_angle``): a shaped
    target turns toward the commanded one at the square-root controller's rate of gain
    1 / ATC_INPUT_TC, its angular acceleration limited to ATC_ACCEL_*_MAX; the angle loop
    tracks the shaped target, and its angular velocity is fed forward to the rate loop. The
    vehicle then follows a command with about ATC_INPUT_TC of lag instead of the angle loop's
    1 / ATC_ANG_*_P. Roll and pitch only: the heading is taken as commanded (with its rate
    fed forward), as without shaping.

    ``sitl/_kernel.c`` transcribes ``inner`` operation for operation (the vehicle runs it
    where it is built): a change here is a change there, or tests/sitl/test_kernel.py fails.
    """
    comp = compensation or MotorCompensation()
    (
        kar, kap, kay, prr, prp, pry, irr, irp, iry, drr, drp, dry, imr, imp, imy, mr, mp, my,
        thrust_scale, rate_hz, spin_min, headroom, shape_k, amr, amp, lin_r, lin_p, step_r,
        step_p, dt_s,
    ) = constants  # fmt: skip
    new = tuple.__new__

    def inner(
        s: RigidBodyState, t: AttitudeTarget, rs: RateState, armed: bool
    ) -> tuple[tuple[float, float, float, float], RateState]:
        if not armed:
            return (0.0, 0.0, 0.0, 0.0), RateState()
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        p, q, r = s[10], s[11], s[12]
        tw, tx, ty, tz, thrust, yaw_ff = t
        ffx = ffy = 0.0
        ffz = yaw_ff
        if shape_k > 0.0:
            sw, sx, sy, sz, wx, wy = rs[6], rs[7], rs[8], rs[9], rs[10], rs[11]
            if sw == 0.0 and sx == 0.0 and sy == 0.0 and sz == 0.0:
                sw, sx, sy, sz = qw, qx, qy, qz
            # the command relative to the shaped target (S⁻¹ ⊗ T), as a rotation vector
            ew = sw * tw + sx * tx + sy * ty + sz * tz
            sgn = 2.0 if ew >= 0.0 else -2.0
            ax = sgn * (sw * tx - sx * tw - sy * tz + sz * ty)
            ay = sgn * (sw * ty + sx * tz - sy * tw - sz * tx)
            az = sgn * (sw * tz - sx * ty + sy * tx - sz * tw)
            # input_shaping_angle; inline where the square-root controller is linear (this
            # runs 400 times a simulated second)
            dx = ax * shape_k if -lin_r < ax < lin_r else _sqrt_step(ax, shape_k, amr, dt_s)
            dy = ay * shape_k if -lin_p < ay < lin_p else _sqrt_step(ay, shape_k, amp, dt_s)
            wx = dx if wx - step_r < dx < wx + step_r else (wx + step_r if dx > wx else wx - step_r)
            wy = dy if wy - step_p < dy < wy + step_p else (wy + step_p if dy > wy else wy - step_p)
            wx = wx if -mr < wx < mr else (mr if wx > 0.0 else -mr)
            wy = wy if -mp < wy < mp else (mp if wy > 0.0 else -mp)
            # Yaw is not shaped: the shaped target turns with the command's heading at once
            # (this airframe's yaw, rotor torque through the rate loop, is not ArduCopter's).
            hx, hy, hz = 0.5 * wx * dt_s, 0.5 * wy * dt_s, 0.5 * az
            sw, sx, sy, sz = (
                sw - sx * hx - sy * hy - sz * hz,
                sx + sw * hx + sy * hz - sz * hy,
                sy + sw * hy + sz * hx - sx * hz,
                sz + sw * hz + sx * hy - sy * hx,
            )
            n = 1.0 / math.sqrt(sw * sw + sx * sx + sy * sy + sz * sz)
            sw, sx, sy, sz = sw * n, sx * n, sy * n, sz * n
            tw, tx, ty, tz = sw, sx, sy, sz
            ffx, ffy = wx, wy
        else:
            sw = sx = sy = sz = wx = wy = 0.0
        # e = q⁻¹ ⊗ target: the rotation still to go, in body axes.
        ew = qw * tw + qx * tx + qy * ty + qz * tz
        ex = qw * tx - qx * tw - qy * tz + qz * ty
        ey = qw * ty + qx * tz - qy * tw - qz * tx
        ez = qw * tz - qx * ty + qy * tx - qz * tw
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        # Conditionals rather than min()/max(): this runs 400 times a simulated second.
        rc_p = 2.0 * kar * ex + ffx
        rc_p = rc_p if -mr < rc_p < mr else (mr if rc_p > 0.0 else -mr)
        rc_q = 2.0 * kap * ey + ffy
        rc_q = rc_q if -mp < rc_q < mp else (mp if rc_q > 0.0 else -mp)
        rc_r = 2.0 * kay * ez + ffz
        rc_r = rc_r if -my < rc_r < my else (my if rc_r > 0.0 else -my)
        e_p, e_q, e_r = rc_p - p, rc_q - q, rc_r - r
        i_p = rs[0] + irr * e_p * dt_s
        i_p = i_p if -imr < i_p < imr else (imr if i_p > 0.0 else -imr)
        i_q = rs[1] + irp * e_q * dt_s
        i_q = i_q if -imp < i_q < imp else (imp if i_q > 0.0 else -imp)
        i_r = rs[2] + iry * e_r * dt_s
        i_r = i_r if -imy < i_r < imy else (imy if i_r > 0.0 else -imy)
        g = comp.gain
        roll = (prr * e_p + i_p - drr * (p - rs[3]) * rate_hz) * g
        pitch = (prp * e_q + i_q - drp * (q - rs[4]) * rate_hz) * g
        yaw = (pry * e_r + i_r - dry * (r - rs[5]) * rate_hz) * g

        # Mixer (QUAD/X): motor 1 FR, 2 RL, 3 FL, 4 RR; 1 and 2 counter-clockwise.
        thr = thrust * thrust_scale * g
        rp1 = 0.5 * (pitch - roll)
        rp3 = 0.5 * (pitch + roll)
        rp2, rp4 = -rp1, -rp3
        rp_span = 2.0 * (abs(rp1) if abs(rp1) > abs(rp3) else abs(rp3))
        if rp_span > headroom:
            k = headroom / rp_span
            rp1, rp2, rp3, rp4 = rp1 * k, rp2 * k, rp3 * k, rp4 * k
            rp_span = headroom
        y = 0.5 * yaw
        y_room = 0.5 * (headroom - rp_span)
        y = y if -y_room < y < y_room else (y_room if y > 0.0 else -y_room)
        m1, m2, m3, m4 = thr + rp1 + y, thr + rp2 + y, thr + rp3 - y, thr + rp4 - y
        hi = m1 if m1 > m2 else m2
        hi = hi if hi > m3 else m3
        hi = hi if hi > m4 else m4
        lo = m1 if m1 < m2 else m2
        lo = lo if lo < m3 else m3
        lo = lo if lo < m4 else m4
        shift = 1.0 - hi if hi > 1.0 else (spin_min - lo if lo < spin_min else 0.0)
        cmd = (m1 + shift, m2 + shift, m3 + shift, m4 + shift)
        state = (i_p, i_q, i_r, p, q, r, sw, sx, sy, sz, wx, wy)
        return cmd, new(RateState, state)

    return inner


def _sqrt_step(error: float, p: float, accel_max: float, dt_s: float) -> float:
    """ArduPilot's ``sqrt_controller`` with its time step: never past the error in one step."""
    rate = sqrt_controller(error, p, accel_max)
    limit = abs(error) / dt_s
    return rate if -limit < rate < limit else (limit if rate > 0.0 else -limit)


@dataclass(frozen=True)
class OuterLaws:
    """The outer loop's controllers, as the autopilot calls them: the Python functions above,
    or ``sitl._kernel``'s transcription of them (the same doubles, bit for bit;
    tests/sitl/test_kernel.py)."""

    shape_reference: Callable[..., Reference]
    shape_to_input: Callable[[Reference, Reference, MotionLimits, float], Reference]
    position_control: Callable[..., tuple[tuple[float, float, float], PositionState]]
    thrust_vector_to_attitude: Callable[
        [tuple[float, float, float], float, float],
        tuple[tuple[float, float, float, float], float],
    ]


PYTHON_LAWS = OuterLaws(
    shape_reference, shape_to_input, position_control, thrust_vector_to_attitude
)
"""The reference, and the fallback where the extension is not built."""
