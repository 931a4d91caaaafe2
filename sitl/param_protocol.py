"""The MAVLink parameter protocol over the vehicle's ParamStore: list, read, set.

Values go out as ArduPilot sends them: the numeric value as a float whatever the type (so an
INT16 of 1500 reads as 1500.0), which is what MAVSDK and QGroundControl expect from ArduPilot.
"""

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.modes import Severity
from sitl.autopilot.params import ParamError, ParamStore
from sitl.mavlink_io import Link


def param_name(raw: object) -> str:
    """A PARAM_* message's 16-character id as text (NUL-padded, or not)."""
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


class ParamProtocol:
    """Answers PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET."""

    def __init__(
        self,
        params: ParamStore,
        say: Callable[[Severity, str], None],
        broadcast: Callable[[mavlink.MAVLink_message], None],
    ) -> None:
        self.params = params
        self.say = say
        self.broadcast = broadcast

    def value(self, name: str) -> mavlink.MAVLink_message:
        spec = self.params.spec(name)
        return mavlink.MAVLink_param_value_message(
            name.encode(),
            float(self.params[name]),
            int(spec.ptype),
            len(self.params),
            self.params.index(name),
        )

    def on_request_list(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        for name in self.params:
            link.send(self.value(name))

    def on_request_read(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        name = param_name(msg.param_id)
        if msg.param_index >= 0:
            name = self.params.name_at(msg.param_index) or ""
        if name in self.params:
            link.send(self.value(name))
        else:
            self.say(Severity.WARNING, f"Param {name or msg.param_index} not found")

    def on_set(self, link: Link, msg: mavlink.MAVLink_message) -> None:
        name = param_name(msg.param_id)
        try:
            self.params.set(name, float(msg.param_value))
        except ParamError as exc:
            self.say(Severity.WARNING, f"Param set failed: {exc}")
            if name not in self.params:
                return
        # ArduPilot answers a set on every link, with the value now in force.
        self.broadcast(self.value(name))
