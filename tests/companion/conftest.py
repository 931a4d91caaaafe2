"""Fixtures of the companion's tests: a real VehicleLink and the scripted vehicle on it."""

from collections.abc import Iterator

import pytest

from companion.vehicle import VehicleLink
from tests.companion.scripted import ScriptedVehicle


@pytest.fixture
def link() -> Iterator[VehicleLink]:
    """The companion's MAVLink client, listening on a free loopback port."""
    link = VehicleLink("udpin:127.0.0.1:0")
    yield link
    link.close()


@pytest.fixture
def vehicle(link: VehicleLink) -> Iterator[ScriptedVehicle]:
    """A scripted ArduCopter + ARVA peer talking to ``link`` over real UDP."""
    vehicle = ScriptedVehicle.on(link)
    yield vehicle
    vehicle.close()
