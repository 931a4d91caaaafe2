"""Airframe parameters of the simulated quadrotor (a 2 kg, 550 mm X-frame search copter) and
the models of the air it flies in, as ArduPilot's own SITL models them.

The air (ArduPilot ``libraries/SITL``, Copter-4.6; ``sitl.physics`` applies these every tick):

- **Air density**, the 1976 U.S. Standard Atmosphere's troposphere at the vehicle's altitude
  AMSL (``air_density_kg_m3``; ArduPilot's ``AP_Baro::get_air_density_for_alt_amsl`` in
  ``AP_Baro/AP_Baro_atmosphere.cpp``, which ``SIM_Frame.cpp`` calls with the vehicle's
  altitude): 1.225 kg/m³ at sea level, 1.157 at 593 m, 0.947 at the default home's 2600 m.
- **Thrust** of each rotor: ``thrust_max_n`` × (ρ / 1.225) × (V / ``voltage_max_v``)² × ω²,
  ω the rotor's speed as a fraction of full speed. ``SIM_Motor.cpp``'s ``calc_thrust`` is
  ½ ρ A (v_out² − v_in²) with the outflow velocity v_out proportional to
  ``voltage / voltage_max`` (its ``voltage_scale``, the pack's voltage under load over the full
  pack's): at a fixed command, thrust is proportional to the density and to the voltage
  squared. At 2600 m a rotor gives 77 % of its sea-level thrust; on a pack sagged from 16.8 V
  to 14.8 V, 78 % of that. (Not modelled: its loss of thrust with the inflow velocity v_in.)
- **Body drag**, quadratic in the air-relative velocity, per body axis: F_i = −½ ρ ``drag_area_m2``
  v_i |v_i| for i = x, y, z of the body (``SIM_Frame.cpp``, ``Frame::calculate_forces``, its
  ``areaCd``).
- **Rotor momentum drag**, linear in the air-relative velocity: each rotor −k √(ρ A_r) √T_r · v,
  k = ``momentum_drag_coef``, A_r a quarter of ``rotor_disc_area_m2`` (``SIM_Motor.cpp``,
  ``momentum_drag``; on an untilted rotor its three components have the same factor).
  No extra linear term is needed for stability: at the physics step the drag's damping is
  10⁻⁴ of what explicit integration tolerates.

The drag coefficients are ArduPilot's default frame's (``SIM_Frame.h``, ``struct Model``
defaults: the frame ``arducopter --model +`` flies), per kilogram. ``Frame::init`` derives its
``areaCd`` from a flight test at a fixed tilt: the 3.0 kg frame holds ``refSpd`` 15.08 m/s at
``refAngle`` 45° at ``refAlt`` 593 m, where the horizontal drag m·g·tan 45° is the momentum drag
(``mdrag_coef`` 0.2, ``disc_area`` 0.385 m²) plus ½ ρ areaCd refSpd², so areaCd = 0.1743 m²
(``ardupilot_area_cd``). For this 2.0 kg airframe the body drag area and the rotor disc area
are both scaled by 2/3, which gives the same drag acceleration at every airspeed and tilt.

In steady level flight at 2600 m (ρ 0.947) the vehicle then holds 5 / 10 / 15 m/s at
10.2° / 25.7° / 40.6° of tilt: a drag of 1.77 / 4.72 / 8.39 m/s² (g·tan tilt; at sea level
2.11 / 5.69 / 10.2 m/s²). ArduCopter 4.6.3's own SITL (``--model +``, home 2600 m), flown on
velocity targets, measured 10.1° at 4.98 m/s, 25.6° at 9.99 m/s, and its ANGLE_MAX of 30° at
11.37 m/s (this airframe: 30.0° at 11.4 m/s). The linear drag used before (0.25 N·s/m) was
1.25 m/s² at 10 m/s, four times too little.
"""

import math
from dataclasses import dataclass

GRAVITY_M_S2 = 9.80665
SEA_LEVEL_DENSITY_KG_M3 = 1.225
"""ISA sea-level density ρ0: thrust is rated at it."""

# The 1976 U.S. Standard Atmosphere, troposphere (ArduPilot's atmospheric_1976_consts):
# ρ = ρ0 (1 - L/T0 · h)^n with h the geopotential altitude R·z/(R + z).
EARTH_RADIUS_M = 6356.766e3
ISA_LAPSE_PER_M = 0.0065 / 288.15
"""Temperature lapse rate over the sea-level temperature, 1/m."""
ISA_DENSITY_EXPONENT = GRAVITY_M_S2 / (0.0065 * 287.053072) - 1.0
"""g / (L·R_specific) − 1 = 4.25588."""
TROPOPAUSE_M = 11000.0
"""Geopotential altitude of the tropopause: above it the 1976 atmosphere is isothermal."""
_TROPOPAUSE_K = 216.65
_R_SPECIFIC = 287.053072

# ArduPilot's default SITL multicopter (SIM_Frame.h, struct Model defaults).
AP_FRAME_MASS_KG = 3.0
AP_REF_SPEED_M_S = 15.08
AP_REF_ANGLE_DEG = 45.0
AP_REF_ALT_M = 593.0
AP_DISC_AREA_M2 = 0.385
AP_MDRAG_COEF = 0.2


def air_density_kg_m3(alt_amsl_m: float) -> float:
    """The 1976 U.S. Standard Atmosphere's density at a geometric altitude AMSL, kg/m³.

    ArduPilot's ``AP_Baro::get_air_density_for_alt_amsl``: the altitude made geopotential, then
    the troposphere's lapse-rate law below 11 km and the isothermal layer above it (continued
    past 20 km, where ArduPilot's table starts warming again: no copter flies there).
    """
    h = EARTH_RADIUS_M * alt_amsl_m / (EARTH_RADIUS_M + alt_amsl_m)  # geopotential
    if h < TROPOPAUSE_M:
        return SEA_LEVEL_DENSITY_KG_M3 * (1.0 - ISA_LAPSE_PER_M * h) ** ISA_DENSITY_EXPONENT
    rho_tropopause = (
        SEA_LEVEL_DENSITY_KG_M3 * (1.0 - ISA_LAPSE_PER_M * TROPOPAUSE_M) ** ISA_DENSITY_EXPONENT
    )
    scale_height_m = _R_SPECIFIC * _TROPOPAUSE_K / GRAVITY_M_S2
    return rho_tropopause * math.exp(-(h - TROPOPAUSE_M) / scale_height_m)


def ardupilot_area_cd() -> float:
    """The default frame's ``areaCd`` (m²) as ArduPilot's ``Frame::init`` derives it."""
    tilt = math.radians(AP_REF_ANGLE_DEG)
    rho = air_density_kg_m3(AP_REF_ALT_M)
    drag_force = AP_FRAME_MASS_KG * GRAVITY_M_S2 * math.tan(tilt)
    airspeed_bf = AP_REF_SPEED_M_S * math.cos(tilt)
    ref_thrust = AP_FRAME_MASS_KG * GRAVITY_M_S2 / math.cos(tilt)
    momentum_drag = (
        math.cos(tilt) * AP_MDRAG_COEF * airspeed_bf * math.sqrt(ref_thrust * rho * AP_DISC_AREA_M2)
    )
    return (drag_force - momentum_drag) / (0.5 * rho * AP_REF_SPEED_M_S**2)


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
    """Thrust of one rotor at full speed, at sea-level density and the full pack's voltage
    (thrust-to-weight 2.2 there; 1.7 at 2600 m)."""
    voltage_max_v: float = 16.8
    """The full pack's voltage (4S), at which ``thrust_max_n`` is rated (ArduPilot's
    ``maxVoltage``)."""
    torque_per_thrust_m: float = 0.016
    """Rotor drag torque per newton of thrust (yaw authority)."""
    motor_tau_s: float = 0.035
    """First-order time constant of a rotor's speed."""
    drag_area_m2: float = ardupilot_area_cd() * 2.0 / AP_FRAME_MASS_KG
    """Body drag area × drag coefficient, per body axis, m²: ArduPilot's default frame's areaCd
    (``ardupilot_area_cd``, 0.17433 m² for 3.0 kg) × 2.0 / 3.0 = 0.11622 m²."""
    rotor_disc_area_m2: float = AP_DISC_AREA_M2 * 2.0 / AP_FRAME_MASS_KG
    """Total disc area of the four rotors, for momentum drag, m²: ArduPilot's ``disc_area``
    (0.385 m² for 3.0 kg) × 2.0 / 3.0 = 0.25667 m² (four 11-inch propellers: 0.245 m²)."""
    momentum_drag_coef: float = AP_MDRAG_COEF
    """ArduPilot's ``mdrag_coef``: each rotor's drag is this × √(ρ·disc) × √thrust × airspeed."""
    spin_min: float = 0.10
    """Idle thrust fraction of an armed motor (ArduCopter's MOT_SPIN_ARM, as thrust)."""

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    @property
    def hover_thrust_fraction(self) -> float:
        """Per-motor thrust fraction that balances gravity at sea level on a full pack."""
        return self.weight_n / (4.0 * self.thrust_max_n)

    def thrust_scale(self, alt_amsl_m: float, voltage_v: float) -> float:
        """Thrust at this altitude and pack voltage over the rated thrust (ρ/ρ0 · (V/Vmax)²)."""
        v = voltage_v / self.voltage_max_v
        return air_density_kg_m3(alt_amsl_m) / SEA_LEVEL_DENSITY_KG_M3 * v * v

    def hover_fraction_at(self, alt_amsl_m: float, voltage_v: float) -> float:
        """Per-motor thrust fraction that balances gravity at this altitude and voltage."""
        return self.hover_thrust_fraction / self.thrust_scale(alt_amsl_m, voltage_v)

    @property
    def roll_torque_per_unit(self) -> float:
        """Roll torque, N·m, for a unit roll command of the mixer (±0.5 thrust per side)."""
        return 4.0 * 0.5 * self.thrust_max_n * self.arm_m * math.sqrt(0.5)

    @property
    def yaw_torque_per_unit(self) -> float:
        """Yaw torque, N·m, for a unit yaw command of the mixer."""
        return 4.0 * 0.5 * self.thrust_max_n * self.torque_per_thrust_m
