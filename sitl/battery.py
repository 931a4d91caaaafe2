"""A 4S lithium-polymer battery: charge drawn by the rotors, voltage sagging with load.

The rotors draw power, not current: by momentum theory a rotor's induced power is
T^1.5 / √(2ρA), so it rises with thrust to the power 1.5 and, for the same thrust, by √(ρ0/ρ)
in thinner air (14 % more at 2600 m). ``POWER_PER_THRUST15`` makes a 2 kg hover at sea level
on a full pack draw 17.4 A, 19.8 A at 2600 m; as the voltage falls the current rises, and a
10 Ah pack hovers for about 31 minutes at sea level, 27 at 2600 m.
The pack's voltage is its open-circuit voltage (linear in the state of charge between
``CELL_EMPTY_V`` and ``CELL_FULL_V``) less the internal resistance's drop, and the current is
what delivers that power at that voltage: I = P / (V_oc − R·I). The rotors' thrust falls with
this voltage (``sitl.airframe``): a sagging pack needs more throttle for the same thrust.
"""

import math
from typing import NamedTuple

from sitl.airframe import SEA_LEVEL_DENSITY_KG_M3

CELLS = 4
CELL_FULL_V = 4.2
CELL_EMPTY_V = 3.3
INTERNAL_RESISTANCE_OHM = 0.02
POWER_PER_THRUST15 = 6.40
"""Electrical power per rotor, W per N^1.5 of thrust at sea-level density."""
AVIONICS_W = 8.4
"""Flight controller, receiver, radios (0.5 A at 16.8 V)."""


class BatteryState(NamedTuple):
    consumed_mah: float = 0.0
    current_a: float = 0.0
    voltage_v: float = CELLS * CELL_FULL_V

    def remaining_fraction(self, capacity_mah: float) -> float:
        return max(0.0, 1.0 - self.consumed_mah / capacity_mah)


def open_circuit_v(consumed_mah: float, capacity_mah: float) -> float:
    """The pack's voltage at rest after drawing ``consumed_mah``."""
    soc = max(0.0, 1.0 - consumed_mah / capacity_mah)
    return CELLS * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * soc)


def battery_step(
    state: BatteryState,
    thrusts_n: tuple[float, float, float, float],
    capacity_mah: float,
    dt_s: float,
    air_density_kg_m3: float = SEA_LEVEL_DENSITY_KG_M3,
) -> BatteryState:
    """Deliver the rotors' power for ``dt_s``; the voltage follows charge and load."""
    thin_air = math.sqrt(SEA_LEVEL_DENSITY_KG_M3 / air_density_kg_m3)
    power = AVIONICS_W + POWER_PER_THRUST15 * thin_air * sum(
        t * math.sqrt(t) for t in thrusts_n if t > 0
    )
    v_oc = open_circuit_v(state.consumed_mah, capacity_mah)
    # P = I (V_oc − R I): the smaller root; beyond the pack's maximum power, that maximum.
    r = INTERNAL_RESISTANCE_OHM
    disc = v_oc * v_oc - 4.0 * r * power
    current = (v_oc - math.sqrt(disc)) / (2.0 * r) if disc > 0.0 else v_oc / (2.0 * r)
    consumed = state.consumed_mah + current * dt_s / 3.6
    return BatteryState(consumed, current, v_oc - r * current)
