"""Fixtures of the end-to-end tests: a ground station on a free port and SITL processes.

The ground station binds ``udpin:127.0.0.1:0`` (the kernel picks a free port) and the SITL is
started with ``--out udpout:127.0.0.1:<that port>``: no port is guessed, so parallel test
workers cannot collide. Every process started here is stopped at teardown.
"""

import pathlib
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass

import pytest

from tests.e2e.mavclient import GroundStation, SitlProcess, ground_station, mavlink, sitl

IDEAL_WORLD = pathlib.Path(__file__).parent / "data" / "ideal_world.yaml"
"""The default avalanche with ``realism: ideal``: the SITL's control laws, measured in still air
with the estimate the truth (as ArduPilot's own autotests measure theirs)."""
REALISTIC_WORLD = pathlib.Path(__file__).parents[2] / "configs" / "world.yaml"


@dataclass
class Connected:
    """A running SITL and a ground station that has heard it."""

    gs: GroundStation
    proc: SitlProcess

    def stop(self) -> str:
        """Stop the SITL; everything it printed (its last line reports dropped datagrams)."""
        return self.proc.stop()


Launch = Callable[..., Connected]


@pytest.fixture
def launch(tmp_path: pathlib.Path) -> Iterator[Launch]:
    """``launch(speedup=10, extra=(), world=IDEAL_WORLD, fix=True)`` starts a SITL and
    connects to it.

    Waits for the autopilot's first HEARTBEAT and, with ``fix``, for the GPS fix.
    """
    with ExitStack() as stack:

        def start(
            speedup: float = 10.0,
            extra: Sequence[str] = (),
            world: pathlib.Path = IDEAL_WORLD,
            fix: bool = True,
            more_outs: Sequence[str] = (),
        ) -> Connected:
            gs = ground_station()
            stack.callback(gs.close)
            run_dir = tmp_path / f"run{len(list(tmp_path.glob('run*')))}"
            proc = stack.enter_context(
                sitl(
                    run_dir,
                    [f"udpout:127.0.0.1:{gs.port}", *more_outs],
                    speedup=speedup,
                    world=world,
                    extra=extra,
                )
            )
            gs.vehicle_heartbeat(timeout_s=30.0)
            if fix:
                gs.wait_gps_fix()
            return Connected(gs, proc)

        yield start


@pytest.fixture
def vehicle(launch: Launch) -> Connected:
    """A SITL at ``--speedup 10`` with GPS fix, on the ground, disarmed."""
    return launch()


@pytest.fixture
def flying(vehicle: Connected) -> Connected:
    """The vehicle hovering at 10 m in GUIDED, LOCAL_POSITION_NED streamed at 10 Hz."""
    gs = vehicle.gs
    assert gs.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10) == 0
    gs.take_off(10.0)
    gs.until(lambda g: g.speed() < 0.1 and abs(g.local_ned()[2] + 10.0) < 0.2, 15.0)
    return vehicle
