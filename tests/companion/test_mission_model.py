"""When a heard transmitter is given up on (``Contact.approachable``)."""

import math

from companion.mission.model import MAX_APPROACHES, Contact
from companion.vehicle import ArvaReading


def _contact(last_m: float, approaches: int, tried_m: float = math.inf) -> Contact:
    r = ArvaReading(
        time_s=1.0,
        distance_m=last_m,
        flux_body=(1.0, 0.0, 0.0),
        flux_ned=(1.0, 0.0, 0.0),
        n_in_range=1,
        channel=1,
        pos_ned_m=(0.0, 0.0, -10.0),
        attitude=(1.0, 0.0, 0.0, 0.0),
    )
    return Contact(1, r, last_m, last_m, approaches=approaches, tried_m=tried_m)


def test_a_transmitter_is_given_up_after_its_approaches_unless_heard_much_closer() -> None:
    assert _contact(45.0, MAX_APPROACHES - 1, tried_m=44.0).approachable()
    # Three approaches that came no closer than 44 m: heard again at 40 m, still given up ...
    assert not _contact(40.0, MAX_APPROACHES, tried_m=44.0).approachable()
    # ... at 30 m, well inside what any of them reached, it is new evidence.
    assert _contact(30.0, MAX_APPROACHES, tried_m=44.0).approachable()
    # Close in, the margin is 5 m: an approach that reached 8 m is not redone from 6 m.
    assert not _contact(6.0, MAX_APPROACHES, tried_m=8.0).approachable()
    assert _contact(2.5, MAX_APPROACHES, tried_m=8.0).approachable()
