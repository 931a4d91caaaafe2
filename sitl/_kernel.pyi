"""The compiled 400 Hz loop and outer-loop laws (sitl/_kernel.c); ``sitl.vehicle`` uses them."""

from sitl.autopilot.control import (
    AttitudeTarget,
    MotionLimits,
    PositionGains,
    PositionState,
    RateState,
    Reference,
)
from sitl.physics import RigidBodyState

def run(
    ticks: int,
    state: RigidBodyState,
    target: AttitudeTarget,
    rate_state: RateState,
    armed: bool,
    wind: tuple[float, float, float],
    ground: tuple[float, float, float],
    battery_v: float,
    gain: float,
    step_constants: bytes,
    inner_constants: bytes,
    state_type: type[RigidBodyState],
    rate_type: type[RateState],
    /,
) -> tuple[int, RigidBodyState, RateState, RigidBodyState | None]: ...

GRAVITY_M_S2: float

def shape_reference(
    ref: Reference,
    pos_target_ned: tuple[float, float, float] | None,
    vel_target_ned: tuple[float, float, float],
    limits: MotionLimits,
    pos_p: float,
    dt_s: float,
    /,
) -> Reference: ...
def shape_to_input(
    ref: Reference, target: Reference, limits: MotionLimits, dt_s: float, /
) -> Reference: ...
def position_control(
    ref: Reference,
    pos_ned: tuple[float, float, float],
    vel_ned: tuple[float, float, float],
    state: PositionState,
    gains: PositionGains,
    dt_s: float,
    limits: MotionLimits | None = None,
    /,
) -> tuple[tuple[float, float, float], PositionState]: ...
def thrust_vector_to_attitude(
    accel_cmd_ned: tuple[float, float, float], yaw_rad: float, mass_kg: float, /
) -> tuple[tuple[float, float, float, float], float]: ...
def hypot(a: float, b: float, /) -> float: ...
