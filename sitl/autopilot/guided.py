"""ArduCopter's dispatch of SET_POSITION_TARGET_* messages in GUIDED, as a pure function.

As ArduCopter's ``GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned`` (and
``_global_int``): a position, velocity or acceleration triplet of ``type_mask`` counts as
ignored if *any* of its three bits is set (``pos_ignore = type_mask & POS_IGNORE``); yaw and
yaw rate are independent; force is unsupported; and the combinations map onto four kinds of
target:

======================  ================  ===========================
type_mask               kind              ArduCopter call
======================  ================  ===========================
3576 (pos)              POSITION          set_pos_NED_m
3527 (vel)              VELOCITY          set_vel_accel (no accel)
3135 (acc)              ACCELERATION      set_accel
3520 (pos+vel)          POS_VEL_ACCEL     set_pos_vel_accel (no accel)
3072 (pos+vel+acc)      POS_VEL_ACCEL     set_pos_vel_accel
vel+acc                 VELOCITY          set_vel_accel
anything else           STOP              init (stop where it can)
======================  ================  ===========================

So mask 3523 (x and y ignored, z and velocity given) is a velocity target: the z is not
used. SET_POSITION_TARGET_GLOBAL_INT's position + velocity ignores the acceleration
(``set_pos_vel_NED_m``). A message ArduCopter cannot use (an unsupported frame, force, an
insane value) stops the vehicle rather than leaving the last target flying: the caller turns
:class:`SetpointError` into a STOP target.

In the body frames (BODY_NED, BODY_OFFSET_NED) the horizontal vectors are rotated by the
vehicle's heading and yaw is relative; in LOCAL_OFFSET_NED and the body frames positions are
offsets from the current position.
"""

import math
from dataclasses import dataclass
from enum import Enum, IntEnum

POS_IGNORE = 0b0000_0000_0111
VEL_IGNORE = 0b0000_0011_1000
ACC_IGNORE = 0b0001_1100_0000
FORCE_SET = 0b0010_0000_0000
YAW_IGNORE = 0b0100_0000_0000
YAW_RATE_IGNORE = 0b1000_0000_0000

# Anything beyond these is a corrupted or malicious packet, not a flight plan.
MAX_POSITION_M = 100_000.0
MAX_SPEED_M_S = 100.0
MAX_ACCEL_M_S2 = 100.0


class Frame(IntEnum):
    """The MAV_FRAME values GUIDED accepts."""

    GLOBAL = 0
    LOCAL_NED = 1
    GLOBAL_RELATIVE_ALT = 3
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9
    GLOBAL_TERRAIN_ALT = 10
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    GLOBAL_TERRAIN_ALT_INT = 11


LOCAL_FRAMES = {Frame.LOCAL_NED, Frame.LOCAL_OFFSET_NED, Frame.BODY_NED, Frame.BODY_OFFSET_NED}
GLOBAL_FRAMES = {
    Frame.GLOBAL,
    Frame.GLOBAL_INT,
    Frame.GLOBAL_RELATIVE_ALT,
    Frame.GLOBAL_RELATIVE_ALT_INT,
    Frame.GLOBAL_TERRAIN_ALT,
    Frame.GLOBAL_TERRAIN_ALT_INT,
}


BODY_FRAMES = frozenset({Frame.BODY_NED, Frame.BODY_OFFSET_NED})
"""Frames whose x and y are along the vehicle's heading."""
OFFSET_FRAMES = frozenset({Frame.LOCAL_OFFSET_NED, Frame.BODY_NED, Frame.BODY_OFFSET_NED})
"""Frames whose position is relative to the vehicle's."""
TERRAIN_FRAMES = frozenset({Frame.GLOBAL_TERRAIN_ALT, Frame.GLOBAL_TERRAIN_ALT_INT})


class TargetKind(Enum):
    POSITION = "pos"
    VELOCITY = "vel"
    ACCELERATION = "acc"
    POS_VEL_ACCEL = "posvelacc"
    STOP = "stop"


# (Sets made once: an enum member's look-up and hash are Python calls, and a decode runs for
# every setpoint a companion streams.)
WITH_POSITION = frozenset({TargetKind.POSITION, TargetKind.POS_VEL_ACCEL})
WITH_VELOCITY = frozenset({TargetKind.VELOCITY, TargetKind.POS_VEL_ACCEL})
STREAMED = frozenset({TargetKind.VELOCITY, TargetKind.ACCELERATION, TargetKind.POS_VEL_ACCEL})
"""Targets a companion streams: they may carry an acceleration, and GUID_TIMEOUT stops them."""


@dataclass(frozen=True)
class GuidedTarget:
    """A decoded GUIDED target in local NED (m, m/s, m/s²) with its yaw request."""

    kind: TargetKind
    pos_ned_m: tuple[float, float, float] | None
    vel_ned_m_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    type_mask: int
    frame: int


class SetpointError(Exception):
    """The message is ignored; the text says why (for a STATUSTEXT)."""


def _finite(values: tuple[float, ...], limit: float, what: str) -> None:
    for v in values:
        if not math.isfinite(v) or abs(v) > limit:
            raise SetpointError(f"Guided: {what} {v!r} rejected")


def _rotate(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return x * c - y * s, x * s + y * c


def classify(type_mask: int) -> TargetKind:
    """The kind of target a type_mask asks for (force set with accel is refused earlier)."""
    pos = not type_mask & POS_IGNORE
    vel = not type_mask & VEL_IGNORE
    acc = not type_mask & ACC_IGNORE
    if pos and vel:
        return TargetKind.POS_VEL_ACCEL
    if vel:
        return TargetKind.VELOCITY
    if acc and not pos:
        return TargetKind.ACCELERATION
    if pos and not acc:
        return TargetKind.POSITION
    return TargetKind.STOP


def stop(type_mask: int, frame: int) -> GuidedTarget:
    """What a message ArduCopter cannot use becomes: stop (``mode_guided.init(true)``)."""
    return GuidedTarget(
        kind=TargetKind.STOP,
        pos_ned_m=None,
        vel_ned_m_s=(0.0, 0.0, 0.0),
        acc_ned_m_s2=(0.0, 0.0, 0.0),
        yaw_rad=None,
        yaw_rate_rad_s=None,
        type_mask=type_mask,
        frame=frame,
    )


def decode_local(
    *,
    type_mask: int,
    frame: int,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    acc: tuple[float, float, float],
    yaw: float,
    yaw_rate: float,
    current_pos_ned_m: tuple[float, float, float],
    current_yaw_rad: float,
) -> GuidedTarget:
    """Decode SET_POSITION_TARGET_LOCAL_NED; raises SetpointError for messages ArduCopter drops."""
    if frame not in LOCAL_FRAMES:
        raise SetpointError(f"Guided: frame {frame} not supported")
    return _decode(
        type_mask=type_mask,
        frame=Frame(frame),
        pos=pos,
        vel=vel,
        acc=acc,
        yaw=yaw,
        yaw_rate=yaw_rate,
        current_pos_ned_m=current_pos_ned_m,
        current_yaw_rad=current_yaw_rad,
    )


def decode_global(
    *,
    type_mask: int,
    frame: int,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    acc: tuple[float, float, float],
    yaw: float,
    yaw_rate: float,
    current_pos_ned_m: tuple[float, float, float],
    current_yaw_rad: float,
) -> GuidedTarget:
    """Decode SET_POSITION_TARGET_GLOBAL_INT whose position ``pos`` is already local NED.

    The caller converts latitude/longitude/altitude to local NED for the message's altitude
    frame; velocities and accelerations are always NED.
    """
    if frame not in GLOBAL_FRAMES:
        raise SetpointError(f"Guided: frame {frame} not supported")
    fr = Frame(frame)
    kind = classify(type_mask)
    if kind is TargetKind.POS_VEL_ACCEL and fr in TERRAIN_FRAMES:
        raise SetpointError("Guided: terrain altitude with velocity not supported")
    return _decode(
        type_mask=type_mask,
        frame=Frame.LOCAL_NED,
        pos=pos,
        vel=vel,
        acc=acc,
        yaw=yaw,
        yaw_rate=yaw_rate,
        current_pos_ned_m=current_pos_ned_m,
        current_yaw_rad=current_yaw_rad,
        reported_frame=frame,
        pva_uses_accel=False,  # set_pos_vel_NED_m
    )


def _decode(
    *,
    type_mask: int,
    frame: Frame,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    acc: tuple[float, float, float],
    yaw: float,
    yaw_rate: float,
    current_pos_ned_m: tuple[float, float, float],
    current_yaw_rad: float,
    reported_frame: int | None = None,
    pva_uses_accel: bool = True,
) -> GuidedTarget:
    if type_mask & FORCE_SET and not type_mask & ACC_IGNORE:
        raise SetpointError("Guided: force setpoints not supported")
    kind = classify(type_mask)
    body = frame in BODY_FRAMES
    offset = frame in OFFSET_FRAMES
    pos_ned: tuple[float, float, float] | None = None
    vel_ned = (0.0, 0.0, 0.0)
    acc_ned = (0.0, 0.0, 0.0)
    if kind in WITH_POSITION:
        _finite(pos, MAX_POSITION_M, "position")
        x, y = _rotate(pos[0], pos[1], current_yaw_rad) if body else (pos[0], pos[1])
        z = pos[2]
        if offset:
            x, y, z = x + current_pos_ned_m[0], y + current_pos_ned_m[1], z + current_pos_ned_m[2]
        pos_ned = (x, y, z)
    if kind in WITH_VELOCITY:
        _finite(vel, MAX_SPEED_M_S, "velocity")
        vx, vy = _rotate(vel[0], vel[1], current_yaw_rad) if body else (vel[0], vel[1])
        vel_ned = (vx, vy, vel[2])
    use_acc = not type_mask & ACC_IGNORE and kind in STREAMED
    if use_acc and (pva_uses_accel or kind is not TargetKind.POS_VEL_ACCEL):
        _finite(acc, MAX_ACCEL_M_S2, "acceleration")
        ax, ay = _rotate(acc[0], acc[1], current_yaw_rad) if body else (acc[0], acc[1])
        acc_ned = (ax, ay, acc[2])
    yaw_out: float | None = None
    yaw_rate_out: float | None = None
    if not type_mask & YAW_IGNORE:
        _finite((yaw,), 4.0 * math.pi, "yaw")
        yaw_out = yaw + current_yaw_rad if body else yaw
    if not type_mask & YAW_RATE_IGNORE:
        _finite((yaw_rate,), 10.0, "yaw rate")
        yaw_rate_out = yaw_rate
    return GuidedTarget(
        kind=kind,
        pos_ned_m=pos_ned,
        vel_ned_m_s=vel_ned,
        acc_ned_m_s2=acc_ned,
        yaw_rad=yaw_out,
        yaw_rate_rad_s=yaw_rate_out,
        type_mask=type_mask,
        frame=int(reported_frame if reported_frame is not None else frame),
    )
