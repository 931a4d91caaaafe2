"""Airframe parameters of the simulated quadrotor: a 2 kg, 550 mm X-frame search copter."""

import math
from dataclasses import dataclass

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class Airframe:
    """Physical constants of the vehicle (SI units, body frame FRD).

    Motors are numbered as ArduCopter's QUAD/X frame: 1 front-right, 2 rear-left, 3 front-left,
    4 rear-right; 1 and 2 spin counter-clockwise seen from above, 3 and 4 clockwise.
    """

    mass_kg: float = 2.0
    """Take-off mass including battery and ARVA receiver."""
    arm_m: float = 0.275
    """Distance from the centre of mass to each rotor axis."""
    ixx_kg_m2: float = 0.022
    iyy_kg_m2: float = 0.022
    izz_kg_m2: float = 0.040
    thrust_max_n: float = 11.0
    """Thrust of one rotor at full throttle (thrust-to-weight about 2.2)."""
    torque_per_thrust_m: float = 0.016
    """Rotor drag torque per newton of thrust (yaw authority)."""
    motor_tau_s: float = 0.035
    """First-order time constant of a rotor's speed."""
    drag_xy_n_s_m: float = 0.25
    """Linear air drag, horizontal, newton per m/s of air-relative velocity."""
    drag_z_n_s_m: float = 0.40
    """Linear air drag, vertical."""
    spin_min: float = 0.10
    """Idle thrust fraction of an armed motor (ArduCopter's MOT_SPIN_ARM, as thrust)."""

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    @property
    def hover_thrust_fraction(self) -> float:
        """Per-motor thrust fraction that balances gravity."""
        return self.weight_n / (4.0 * self.thrust_max_n)

    @property
    def roll_torque_per_unit(self) -> float:
        """Roll torque, N·m, for a unit roll command of the mixer (±0.5 thrust per side)."""
        return 4.0 * 0.5 * self.thrust_max_n * self.arm_m * math.sqrt(0.5)

    @property
    def yaw_torque_per_unit(self) -> float:
        """Yaw torque, N·m, for a unit yaw command of the mixer."""
        return 4.0 * 0.5 * self.thrust_max_n * self.torque_per_thrust_m
