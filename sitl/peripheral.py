"""The ARVA receiver as an onboard MAVLink peripheral (component 158).

It publishes every reading as ``DEBUG_FLOAT_ARRAY`` named ``ARVA``:

=========  ==========================================================================
data[0]    estimated distance to the locked transmitter, m (−1: none in range)
data[1:4]  unit flux direction in the body frame FRD (sign arbitrary; 0 when none)
data[4]    number of transmitters in range
data[5]    locked transmitter's channel id (−1: none)
=========  ==========================================================================

``time_usec`` is the simulation time of the pose the reading was taken at, so that the
companion can turn the body vector into NED with the attitude of that instant. It accepts
``MAV_CMD_USER_1``: param1 = channel to mark as found (the receiver then locks on the next
strongest, as digital transceivers do in multiple burials), param2 = 1 to unmark all.
"""

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.arva import ArvaReading, ArvaReceiver
from sitl.autopilot.modes import ACCEPTED, CommandResult, Outcome

COMPONENT_ID = mavlink.MAV_COMP_ID_PERIPHERAL
ARRAY_NAME = b"ARVA"
ARRAY_ID = 1


class ArvaPeripheral:
    """Wraps the pure receiver model with its MAVLink face."""

    def __init__(self, receiver: ArvaReceiver) -> None:
        self.receiver = receiver

    @staticmethod
    def heartbeat() -> mavlink.MAVLink_message:
        # MAV_AUTOPILOT_INVALID: ground stations must not mistake it for the vehicle.
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_GENERIC,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )

    @staticmethod
    def message(reading: ArvaReading) -> mavlink.MAVLink_message:
        fx, fy, fz = reading.flux_body
        data = [reading.distance_m, fx, fy, fz, float(reading.n_in_range), float(reading.channel)]
        data += [0.0] * (58 - len(data))
        return mavlink.MAVLink_debug_float_array_message(
            round(reading.time_s * 1e6), ARRAY_NAME, ARRAY_ID, data
        )

    def command(self, command: int, params: tuple[float, ...]) -> Outcome:
        """Handle a COMMAND_LONG/INT addressed to this component."""
        if command != mavlink.MAV_CMD_USER_1:
            return Outcome(CommandResult.UNSUPPORTED, f"ARVA: command {command} unsupported")
        channel, unmark = params[0], params[1]
        if unmark == 1:
            self.receiver.unmark_all()
            return ACCEPTED
        if not math.isfinite(channel) or channel != int(channel):
            return Outcome(CommandResult.DENIED, f"ARVA: bad channel {channel}")
        if not self.receiver.mark(int(channel)):
            return Outcome(CommandResult.DENIED, f"ARVA: no transmitter on channel {int(channel)}")
        return ACCEPTED
