"""The compiled 400 Hz loop (``sitl/_kernel.c``) gives the Python's doubles, bit for bit.

Two vehicles of one seed, one running the Python reference (``Vehicle(compiled=False)``) and
one the kernel, are flown through the same commands in the harsh world (gusts, estimation
errors, sloped snow): a take-off, position steps, a velocity stream, a far target, LAND to a
touchdown, a hard fall to a wreck, and the same without attitude shaping. After every 50 Hz
frame their states, rate-loop states and messages must be equal, not close: a seed gives one
result whichever loop an install has.
"""

import math
import os
from collections.abc import Callable

import numpy as np
import pytest

from avalanche import TerrainPlane
from sitl.autopilot.modes import Mode
from sitl.autopilot.params import ParamStore
from sitl.kernel_status import compiler, problem, stale
from sitl.vehicle import COMPILED, NoiseModel, Vehicle
from sitl.world import REALISM
from tests.sitl.test_autopilot import send

needs_kernel = pytest.mark.skipif(
    not COMPILED,
    reason="sitl._kernel is not in use: not built (no C compiler at install), or older than "
    "sitl/_kernel.c (rebuild: make, or pip install -e .)",
)

HOME_ALT_M = 2600.0
FRAME_TICKS = 8


def _pair(**params: float) -> tuple[Vehicle, Vehicle]:
    harsh = REALISM["harsh"]
    noise = NoiseModel.of(harsh.wind, harsh.gps, harsh.estimator)

    def one(compiled: bool) -> Vehicle:
        store = ParamStore()
        for name, value in params.items():
            store.set(name, value)
        return Vehicle(
            terrain=TerrainPlane(HOME_ALT_M, 0.3, -0.2),
            home_alt_m=HOME_ALT_M,
            rng=np.random.default_rng(7),
            noise=noise,
            params=store,
            compiled=compiled,
        )

    return one(False), one(True)


def _same(python: Vehicle, kernel: Vehicle) -> None:
    assert kernel.clock.tick == python.clock.tick
    assert kernel.state == python.state, f"at tick {python.clock.tick}"
    assert kernel.autopilot.rate_state == python.autopilot.rate_state
    assert kernel.autopilot.messages == python.autopilot.messages
    assert kernel.wrecked == python.wrecked


def _fly(pair: tuple[Vehicle, Vehicle], seconds: float, each_frame=None, ticks=FRAME_TICKS):
    """Both vehicles for ``seconds``, ``ticks`` at a time (the Python one tick by tick)."""
    python, kernel = pair
    for _ in range(python.clock.ticks(seconds) // ticks):
        for v in pair:
            if each_frame is not None:
                each_frame(v)
        for _ in range(ticks):
            python.tick()
        kernel.advance(ticks)
        _same(python, kernel)


def _both(pair: tuple[Vehicle, Vehicle], act: Callable[[Vehicle], object]) -> None:
    for v in pair:
        act(v)


def _take_off(pair: tuple[Vehicle, Vehicle]) -> None:
    _fly(pair, 2.5)
    _both(pair, lambda v: v.autopilot.set_mode(Mode.GUIDED, v.time_s))
    _both(pair, lambda v: v.autopilot.arm(v.time_s))
    _both(pair, lambda v: v.autopilot.takeoff(10.0, v.time_s))
    _fly(pair, 10.0)
    assert pair[0].state.pos_d_m < pair[0].ground_down_m(0.0, 0.0) - 9.0


@needs_kernel
def test_a_whole_flight_to_a_touchdown_is_the_same_in_both_loops() -> None:
    pair = _pair()
    _take_off(pair)
    _both(pair, lambda v: send(v, 3576, pos=(30.0, 0.0, -12.0)))
    _fly(pair, 8.0)
    _fly(pair, 6.0, each_frame=lambda v: send(v, 3527, vel=(1.0, 4.0, 0.0)))
    _both(pair, lambda v: send(v, 3576, pos=(99_999.0, 0.0, -12.0)))
    _fly(pair, 4.0)
    _both(pair, lambda v: v.autopilot.set_mode(Mode.LAND, v.time_s))
    _fly(pair, 30.0)
    python = pair[0]
    assert not python.autopilot.armed, "landed and disarmed"
    assert any("Hit ground" in t for _, t in python.autopilot.messages)


@needs_kernel
def test_a_fall_to_a_wreck_is_the_same_in_both_loops() -> None:
    pair = _pair()
    _take_off(pair)
    _both(pair, lambda v: v.autopilot.disarm(v.time_s, force=True))
    _fly(pair, 4.0)
    assert pair[0].wrecked
    _fly(pair, 1.0)


@needs_kernel
def test_without_attitude_shaping_and_in_odd_batches_it_is_the_same() -> None:
    pair = _pair(ATC_RATE_FF_ENAB=0)
    _take_off(pair)
    start = pair[0].state.pos_ned_m
    _both(pair, lambda v: send(v, 3576, pos=(-20.0, 15.0, -8.0)))
    _fly(pair, 10.0, ticks=3)
    assert math.dist(pair[0].state.pos_ned_m, start) > 15.0, "it flew toward the target"


def test_a_build_older_than_its_source_is_not_used(tmp_path) -> None:
    """After a checkout that changed _kernel.c, the old build may no longer be the Python's
    twin: the vehicle runs the Python (with a warning) until it is rebuilt."""
    source, built = tmp_path / "_kernel.c", tmp_path / "_kernel.so"
    source.write_text("/* new */")
    built.write_bytes(b"\x7fELF")
    os.utime(built, (1_000_000, 1_000_000))
    os.utime(source, (2_000_000, 2_000_000))
    assert stale(source, built)
    os.utime(built, (3_000_000, 3_000_000))
    assert not stale(source, built)
    source.unlink()  # an installed wheel: no source beside the build
    assert not stale(source, built)


@pytest.mark.skipif(
    compiler() is None, reason="no C compiler or Python headers: the Python loop is the install's"
)
def test_where_there_is_a_c_compiler_the_kernel_is_built_and_in_use() -> None:
    """A _kernel.c that does not compile must not pass unnoticed: the extension is optional
    (an install without a compiler goes on), so without this the tests above would skip."""
    assert problem() is None, f"{problem()} (see: python setup.py build_ext --inplace)"
    assert COMPILED
