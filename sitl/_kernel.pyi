"""The compiled 400 Hz loop (sitl/_kernel.c): ``Vehicle._inner`` is its one caller."""

from sitl.autopilot.control import AttitudeTarget, RateState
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
) -> tuple[int, RigidBodyState, RateState, RigidBodyState | None]: ...
