"""A 4S lithium-polymer battery: charge drawn by the rotors, voltage sagging with load."""

import math
from typing import NamedTuple

CELLS = 4
CELL_FULL_V = 4.2
CELL_EMPTY_V = 3.3
INTERNAL_RESISTANCE_OHM = 0.02
# Electrical current per rotor as k·T^1.5 (momentum theory: power ∝ thrust^1.5); k gives about
# 17 A in a 2 kg hover, so a 10 Ah pack hovers for about 35 minutes.
CURRENT_PER_THRUST15 = 0.39
AVIONICS_A = 0.5


class BatteryState(NamedTuple):
    consumed_mah: float = 0.0
    current_a: float = 0.0
    voltage_v: float = CELLS * CELL_FULL_V

    def remaining_fraction(self, capacity_mah: float) -> float:
        return max(0.0, 1.0 - self.consumed_mah / capacity_mah)


def battery_step(
    state: BatteryState,
    thrusts_n: tuple[float, float, float, float],
    capacity_mah: float,
    dt_s: float,
) -> BatteryState:
    """Draw the rotors' current for ``dt_s``; the voltage follows charge and load."""
    current = AVIONICS_A + CURRENT_PER_THRUST15 * sum(t * math.sqrt(t) for t in thrusts_n if t > 0)
    consumed = state.consumed_mah + current * dt_s / 3.6
    soc = max(0.0, 1.0 - consumed / capacity_mah)
    open_circuit = CELLS * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * soc)
    return BatteryState(consumed, current, open_circuit - INTERNAL_RESISTANCE_OHM * current)
