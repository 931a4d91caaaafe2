"""GUIDED's SET_POSITION_TARGET_* dispatch, as ArduCopter does it (sitl.autopilot.guided).

The table a companion relies on: which type_mask flies which kind of target, how partial
triplets count, what is refused, and how the offset and body frames turn a message into a
local NED target.
"""

import math
from typing import Any

import pytest

from sitl.autopilot.guided import (
    ACC_IGNORE,
    FORCE_SET,
    POS_IGNORE,
    VEL_IGNORE,
    YAW_IGNORE,
    YAW_RATE_IGNORE,
    Frame,
    SetpointError,
    TargetKind,
    classify,
    decode_global,
    decode_local,
)

POS_ONLY = 3576
VEL_ONLY = 3527
ACC_ONLY = 3135
POS_VEL = 3520
POS_VEL_ACC = 3072
YAW_BITS = YAW_IGNORE | YAW_RATE_IGNORE
HERE = (10.0, -20.0, -15.0)
"""The vehicle's current position, local NED m."""
POS = (1.0, 2.0, -3.0)
VEL = (0.5, -1.5, 0.25)
ACC = (0.1, 0.2, -0.3)


def local(
    mask: int,
    frame: int = Frame.LOCAL_NED,
    *,
    pos: tuple[float, float, float] = POS,
    vel: tuple[float, float, float] = VEL,
    acc: tuple[float, float, float] = ACC,
    yaw: float = 0.5,
    yaw_rate: float = 0.2,
    here: tuple[float, float, float] = HERE,
    heading_rad: float = 0.0,
):
    return decode_local(
        type_mask=mask,
        frame=frame,
        pos=pos,
        vel=vel,
        acc=acc,
        yaw=yaw,
        yaw_rate=yaw_rate,
        current_pos_ned_m=here,
        current_yaw_rad=heading_rad,
    )


def test_mask_constants_are_mavlinks() -> None:
    assert POS_IGNORE | VEL_IGNORE | ACC_IGNORE | FORCE_SET | YAW_IGNORE | YAW_RATE_IGNORE == 0xFFF
    assert POS_ONLY == VEL_IGNORE | ACC_IGNORE | YAW_BITS
    assert VEL_ONLY == POS_IGNORE | ACC_IGNORE | YAW_BITS
    assert ACC_ONLY == POS_IGNORE | VEL_IGNORE | YAW_BITS
    assert POS_VEL == ACC_IGNORE | YAW_BITS
    assert POS_VEL_ACC == YAW_BITS


# --- the dispatch table -----------------------------------------------------------------------


@pytest.mark.parametrize("yaw_bits", [YAW_BITS, YAW_IGNORE, YAW_RATE_IGNORE, 0])
@pytest.mark.parametrize(
    ("mask", "kind", "pos", "vel", "acc"),
    [
        (POS_ONLY, TargetKind.POSITION, POS, (0, 0, 0), (0, 0, 0)),
        (VEL_ONLY, TargetKind.VELOCITY, None, VEL, (0, 0, 0)),
        (ACC_ONLY, TargetKind.ACCELERATION, None, (0, 0, 0), ACC),
        (POS_VEL, TargetKind.POS_VEL_ACCEL, POS, VEL, (0, 0, 0)),
        (POS_VEL_ACC, TargetKind.POS_VEL_ACCEL, POS, VEL, ACC),
        (POS_IGNORE | YAW_BITS, TargetKind.VELOCITY, None, VEL, ACC),  # vel + acc
        (VEL_IGNORE | YAW_BITS, TargetKind.STOP, None, (0, 0, 0), (0, 0, 0)),  # pos + acc
        (
            POS_IGNORE | VEL_IGNORE | ACC_IGNORE | YAW_BITS,
            TargetKind.STOP,
            None,
            (0, 0, 0),
            (0, 0, 0),
        ),
    ],
)
def test_type_mask_selects_arducopters_target(
    mask: int, kind: TargetKind, pos, vel, acc, yaw_bits: int
) -> None:
    mask = (mask & ~YAW_BITS) | yaw_bits
    assert classify(mask) is kind
    t = local(mask)
    assert t.kind is kind
    assert t.pos_ned_m == pos
    assert t.vel_ned_m_s == pytest.approx(vel)
    assert t.acc_ned_m_s2 == pytest.approx(acc)
    # Yaw and yaw rate are independent of the triplets and of each other.
    assert t.yaw_rad == (None if yaw_bits & YAW_IGNORE else 0.5)
    assert t.yaw_rate_rad_s == (None if yaw_bits & YAW_RATE_IGNORE else 0.2)
    assert (t.type_mask, t.frame) == (mask, Frame.LOCAL_NED)


@pytest.mark.parametrize("ignored_bits", [0b001, 0b010, 0b100, 0b011, 0b110, 0b101])
def test_a_partially_ignored_triplet_counts_as_ignored(ignored_bits: int) -> None:
    """As ArduCopter (``pos_ignore = type_mask & POS_IGNORE``): any bit of a triplet set, and
    the whole triplet is ignored."""
    # A position target with some of its bits set: nothing left to fly, so stop.
    assert local(POS_ONLY | ignored_bits).kind is TargetKind.STOP
    # Velocity partly cleared on a position target: velocity still ignored, position only.
    t = local(POS_ONLY & ~(ignored_bits << 3))
    assert t.kind is TargetKind.POSITION
    assert t.vel_ned_m_s == (0.0, 0.0, 0.0)
    # Position partly cleared on a velocity target: position still ignored, velocity only.
    t = local(VEL_ONLY & ~ignored_bits)
    assert t.kind is TargetKind.VELOCITY
    assert t.pos_ned_m is None
    # Acceleration partly flagged on an acceleration target: nothing left, stop.
    assert local(ACC_ONLY | (ignored_bits << 6)).kind is TargetKind.STOP


def test_mask_3523_is_a_velocity_target_whose_z_is_not_flown() -> None:
    """x and y ignored, z and velocity given: ArduCopter flies the velocity, not to z."""
    t = local(3523, pos=(0.0, 0.0, -40.0))
    assert t.kind is TargetKind.VELOCITY
    assert t.pos_ned_m is None
    assert t.vel_ned_m_s == VEL


@pytest.mark.parametrize("mask", [ACC_ONLY, POS_VEL_ACC, POS_IGNORE | YAW_BITS])
def test_force_setpoints_are_refused(mask: int) -> None:
    with pytest.raises(SetpointError, match="force"):
        local(mask | FORCE_SET)


@pytest.mark.parametrize("mask", [POS_ONLY, VEL_ONLY, POS_VEL])
def test_force_bit_without_acceleration_is_harmless(mask: int) -> None:
    assert local(mask | FORCE_SET).kind is classify(mask)


# --- values -----------------------------------------------------------------------------------

NAN, INF = math.nan, math.inf


@pytest.mark.parametrize(
    ("mask", "field", "bad"),
    [
        (POS_ONLY, "pos", (NAN, 0.0, 0.0)),
        (POS_ONLY, "pos", (0.0, INF, 0.0)),
        (POS_ONLY, "pos", (0.0, 0.0, 1e9)),
        (POS_VEL, "pos", (-2e5, 0.0, 0.0)),
        (VEL_ONLY, "vel", (NAN, 0.0, 0.0)),
        (VEL_ONLY, "vel", (0.0, 0.0, -INF)),
        (VEL_ONLY, "vel", (500.0, 0.0, 0.0)),
        (POS_VEL, "vel", (0.0, 101.0, 0.0)),
        (ACC_ONLY, "acc", (0.0, NAN, 0.0)),
        (ACC_ONLY, "acc", (0.0, 0.0, 1e4)),
        (POS_VEL_ACC, "acc", (INF, 0.0, 0.0)),
        (POS_ONLY & ~YAW_IGNORE, "yaw", NAN),
        (POS_ONLY & ~YAW_IGNORE, "yaw", 1e6),
        (VEL_ONLY & ~YAW_RATE_IGNORE, "yaw_rate", INF),
        (VEL_ONLY & ~YAW_RATE_IGNORE, "yaw_rate", 100.0),
    ],
)
@pytest.mark.parametrize("frame", [Frame.LOCAL_NED, Frame.BODY_OFFSET_NED])
def test_nan_and_absurd_values_are_refused(mask: int, field: str, bad, frame: int) -> None:
    with pytest.raises(SetpointError, match="rejected"):
        local(mask, frame, **{field: bad})


@pytest.mark.parametrize(
    ("mask", "field"),
    [
        (POS_ONLY, "vel"),
        (POS_ONLY, "acc"),
        (VEL_ONLY, "pos"),
        (VEL_ONLY, "acc"),
        (ACC_ONLY, "pos"),
        (POS_VEL, "acc"),
    ],
)
def test_garbage_in_an_ignored_triplet_does_not_matter(mask: int, field: str) -> None:
    garbage: dict[str, Any] = {field: (NAN, INF, 1e12)}
    t = local(mask, **garbage, yaw=NAN, yaw_rate=INF)
    assert t.kind is classify(mask)
    assert t.yaw_rad is None and t.yaw_rate_rad_s is None


def test_largest_sane_values_are_accepted() -> None:
    t = local(POS_VEL_ACC & ~YAW_BITS, pos=(1e5, -1e5, -1e3), vel=(100, 0, -5), acc=(0, 100, 0))
    assert t.pos_ned_m == (1e5, -1e5, -1e3)
    t = local(POS_ONLY & ~YAW_IGNORE, yaw=-4 * math.pi + 1e-9)
    assert t.yaw_rad == pytest.approx(-4 * math.pi)


# --- frames -----------------------------------------------------------------------------------


@pytest.mark.parametrize("heading_deg", [0.0, 30.0, 90.0, -135.0, 180.0])
def test_body_frames_rotate_by_heading_and_offset_by_position(heading_deg: float) -> None:
    psi = math.radians(heading_deg)
    c, s = math.cos(psi), math.sin(psi)
    for frame in (Frame.BODY_NED, Frame.BODY_OFFSET_NED):
        t = local(POS_VEL_ACC & ~YAW_IGNORE, frame, heading_rad=psi, yaw=0.25)
        # Forward/right in the body are north/east rotated by the heading; down stays down.
        x, y, z = POS
        assert t.pos_ned_m == pytest.approx(
            (HERE[0] + x * c - y * s, HERE[1] + x * s + y * c, HERE[2] + z)
        )
        vx, vy, vz = VEL
        assert t.vel_ned_m_s == pytest.approx((vx * c - vy * s, vx * s + vy * c, vz))
        ax, ay, az = ACC
        assert t.acc_ned_m_s2 == pytest.approx((ax * c - ay * s, ax * s + ay * c, az))
        # Yaw is relative to the current heading.
        assert t.yaw_rad == pytest.approx(psi + 0.25)
        assert t.frame == frame


def test_body_frame_forward_step_goes_where_the_nose_points() -> None:
    """A companion asking for 5 m ahead of a vehicle facing east gets 5 m east of it."""
    t = local(POS_ONLY, Frame.BODY_OFFSET_NED, pos=(5.0, 0.0, 0.0), heading_rad=math.pi / 2)
    assert t.pos_ned_m == pytest.approx((HERE[0], HERE[1] + 5.0, HERE[2]))
    t = local(VEL_ONLY, Frame.BODY_NED, vel=(2.0, 0.0, 0.0), heading_rad=math.pi)
    assert t.vel_ned_m_s == pytest.approx((-2.0, 0.0, 0.0))


@pytest.mark.parametrize("heading_deg", [0.0, 77.0])
def test_local_offset_frame_offsets_position_only(heading_deg: float) -> None:
    t = local(
        POS_VEL_ACC & ~YAW_IGNORE,
        Frame.LOCAL_OFFSET_NED,
        heading_rad=math.radians(heading_deg),
        yaw=0.25,
    )
    assert t.pos_ned_m == pytest.approx(tuple(h + p for h, p in zip(HERE, POS, strict=True)))
    assert t.vel_ned_m_s == VEL
    assert t.acc_ned_m_s2 == ACC
    assert t.yaw_rad == 0.25  # absolute: only the body frames make yaw relative
    assert t.frame == Frame.LOCAL_OFFSET_NED


def test_local_ned_is_absolute() -> None:
    t = local(POS_VEL & ~YAW_IGNORE, heading_rad=1.0, yaw=0.25)
    assert t.pos_ned_m == POS
    assert t.vel_ned_m_s == VEL
    assert t.yaw_rad == 0.25


@pytest.mark.parametrize("frame", [0, 2, 3, 4, 5, 6, 10, 11, 12, 20, 21, 255])
def test_local_message_refuses_other_frames(frame: int) -> None:
    with pytest.raises(SetpointError, match=f"frame {frame} not supported"):
        local(POS_ONLY, frame)


def glob(mask: int, frame: int, **kw: Any):
    args: dict[str, Any] = {
        "type_mask": mask,
        "frame": frame,
        "pos": POS,
        "vel": VEL,
        "acc": ACC,
        "yaw": 0.5,
        "yaw_rate": 0.2,
        "current_pos_ned_m": HERE,
        "current_yaw_rad": 1.0,
    }
    args.update(kw)
    return decode_global(**args)


@pytest.mark.parametrize("frame", [0, 3, 5, 6, 10, 11])
@pytest.mark.parametrize("mask", [POS_ONLY, VEL_ONLY, ACC_ONLY])
def test_global_message_position_is_absolute_and_frame_reported(frame: int, mask: int) -> None:
    t = glob(mask & ~YAW_IGNORE, frame)
    assert t.kind is classify(mask)
    if t.kind is TargetKind.POSITION:
        assert t.pos_ned_m == POS
    assert t.yaw_rad == 0.5  # no body frames here: yaw is absolute
    assert t.frame == frame


@pytest.mark.parametrize("frame", [1, 7, 8, 9, 2, 12, 99])
def test_global_message_refuses_local_and_unknown_frames(frame: int) -> None:
    with pytest.raises(SetpointError, match="not supported"):
        glob(POS_ONLY, frame)


@pytest.mark.parametrize("frame", [10, 11])
def test_terrain_altitude_with_velocity_is_refused(frame: int) -> None:
    with pytest.raises(SetpointError, match="terrain"):
        glob(POS_VEL, frame)
    assert glob(POS_ONLY, frame).kind is TargetKind.POSITION


def test_global_message_refuses_bad_values() -> None:
    with pytest.raises(SetpointError):
        glob(VEL_ONLY, 6, vel=(NAN, 0.0, 0.0))
    with pytest.raises(SetpointError):
        glob(POS_ONLY | 0, 6, pos=(INF, 0.0, 0.0))
    with pytest.raises(SetpointError, match="force"):
        glob(ACC_ONLY | FORCE_SET, 6)
