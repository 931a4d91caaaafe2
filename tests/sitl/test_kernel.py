"""The compiled loops (``sitl/_kernel.c``) give the Python's doubles, bit for bit.

Two vehicles of one seed, one running the Python reference (``Vehicle(compiled=False)``) and
one the kernel (the 400 Hz loop and the outer loop's laws), are flown through the same
commands in the harsh world (gusts, estimation errors, sloped snow): a take-off, position
steps, a velocity stream, a moving position-velocity input, a far target, LAND to a
touchdown, a hard fall to a wreck, and the same without attitude shaping. After every 50 Hz
frame their states, references, controller states and messages must be equal, not close: a
seed gives one result whichever loop an install has. The laws are also fed random and
degenerate inputs (zero limits, huge and subnormal numbers): the same doubles, or the same
exception.
"""

import dataclasses
import math
import os
import pathlib
import types
from collections.abc import Callable

import numpy as np
import pytest

from avalanche import TerrainPlane
from sitl import airframe, kernel_status
from sitl.autopilot import control
from sitl.autopilot.modes import Mode
from sitl.autopilot.params import ParamStore
from sitl.kernel_status import compiler, problem, stale
from sitl.vehicle import COMPILED, COMPILED_LAWS, NoiseModel, Vehicle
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
    assert kernel.autopilot.ref == python.autopilot.ref
    assert kernel.autopilot.pos_state == python.autopilot.pos_state
    assert kernel.autopilot.att_target == python.autopilot.att_target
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
    t0 = pair[0].time_s

    def moving(v: Vehicle) -> None:  # a position-velocity input, as Ruckig's setpoints are
        t = v.time_s - t0
        send(v, 3072, pos=(2.0 * t, -3.0 * t, -12.0), vel=(2.0, -3.0, 0.0))

    _fly(pair, 5.0, each_frame=moving)
    _both(pair, lambda v: send(v, 3576, pos=(30.0, 0.0, -12.0)))
    _fly(pair, 8.0)
    _fly(pair, 6.0, each_frame=lambda v: send(v, 3527, vel=(1.0, 4.0, 0.0)))
    _both(pair, lambda v: send(v, 3576, pos=(99_999.0, 0.0, -12.0)))
    _fly(pair, 4.0)
    _both(pair, lambda v: v.autopilot.set_mode(Mode.LAND, v.time_s))
    _fly(pair, 90.0)  # on the hillside it flew into, the land detector takes its time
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


GAIN_FIELDS = [f.name for f in dataclasses.fields(control.PositionGains)]


def _law_cases(rng: np.random.Generator, n: int):
    def x(scale: float = 10.0) -> float:
        r = rng.random()
        if r < 0.03:
            return 0.0
        if r < 0.06:
            return float(rng.choice([1e-12, -1e-10, 1e-9, 2.5, 1e300, 5e-324, -0.0]))
        return float(rng.normal() * scale)

    def v3() -> tuple[float, float, float]:
        return x(), x(), x()

    for _ in range(n):
        zero = rng.random() < 0.1  # limits with zeros: the Python divides by them, and raises
        limits = control.MotionLimits(
            *(0.0 if zero and rng.random() < 0.5 else abs(x(5)) + 0.1 for _ in range(7))
        )
        gains = control.PositionGains(
            **{f: abs(x(2)) for f in GAIN_FIELDS[:8]},
            angle_max_rad=float(rng.uniform(0.1, 1.2)),
            vel_xy_filt_e_hz=abs(x(5)) if rng.random() < 0.5 else 0.0,
            vel_xy_filt_d_hz=abs(x(5)) if rng.random() < 0.5 else 0.0,
        )
        ref = control.Reference(*(x() for _ in range(9)))
        target = control.Reference(*(x() for _ in range(9)))
        dt = 0.02 if rng.random() < 0.9 else abs(x(0.1))
        state = control.PositionState._make([*(x(1) for _ in range(11)), rng.random() < 0.8])
        pos = None if rng.random() < 0.3 else v3()
        yield "shape_reference", (ref, pos, v3(), limits, abs(x(1)), dt)
        yield "shape_to_input", (ref, target, limits, dt)
        yield "position_control", (ref, v3(), v3(), state, gains, dt, limits)
        yield "position_control", (ref, v3(), v3(), state, gains, dt)
        yield "thrust_vector_to_attitude", (v3(), x(3), abs(x(1)) + 0.5)


def _outcome(fn: Callable[..., object], args: tuple[object, ...]) -> tuple[object, ...]:
    try:
        return ("value", fn(*args))
    except ArithmeticError as e:  # ZeroDivisionError, OverflowError
        return (type(e).__name__, str(e))
    except ValueError as e:  # math domain error
        return ("ValueError", str(e))


def _bits(value: object) -> object:
    """Floats by their bits (0.0 and -0.0 differ; NaN equals NaN), types kept."""
    if isinstance(value, tuple):
        return type(value), tuple(_bits(v) for v in value)
    if isinstance(value, float):
        return float, float.hex(value) if not math.isnan(value) else "nan"
    return type(value), value


@needs_kernel
def test_the_outer_laws_give_the_pythons_doubles_or_its_exception() -> None:
    assert COMPILED_LAWS is not None
    rng = np.random.default_rng(11)
    raised = 0
    for name, args in _law_cases(rng, 3000):
        python = _outcome(getattr(control.PYTHON_LAWS, name), args)
        kernel = _outcome(getattr(COMPILED_LAWS, name), args)
        assert _bits(kernel) == _bits(python), f"{name}{args}"
        raised += python[0] != "value"
    assert raised > 100, "degenerate inputs were tried"


@needs_kernel
def test_the_kernels_hypot_is_pythons_from_subnormal_to_huge() -> None:
    _kernel = kernel_status.load()[0]
    assert _kernel is not None
    rng = np.random.default_rng(5)
    exponents = rng.integers(-1074, 1023, size=(30_000, 2))
    values = rng.choice([-1.0, 1.0], size=(30_000, 2)) * rng.random((30_000, 2)) * 2.0**exponents
    values[::3, 1] = values[::3, 0] * rng.random(10_000)  # comparable magnitudes
    for a, b in values.tolist():
        assert _kernel.hypot(a, b) == math.hypot(a, b), (a, b)
    for a, b in [(0.0, -0.0), (math.inf, math.nan), (math.nan, 1.0), (5e-324, 5e-324)]:
        assert _bits(_kernel.hypot(a, b)) == _bits(math.hypot(a, b))
    assert _kernel.GRAVITY_M_S2 == airframe.GRAVITY_M_S2


def test_a_vehicle_flies_on_the_laws_its_install_has() -> None:
    v = Vehicle(
        terrain=TerrainPlane.flat(HOME_ALT_M), home_alt_m=HOME_ALT_M, rng=np.random.default_rng(1)
    )
    assert v.autopilot.laws is (COMPILED_LAWS if COMPILED else control.PYTHON_LAWS)
    python = Vehicle(
        terrain=TerrainPlane.flat(HOME_ALT_M),
        home_alt_m=HOME_ALT_M,
        rng=np.random.default_rng(1),
        compiled=False,
    )
    assert python.autopilot.laws is control.PYTHON_LAWS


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
    why = problem()
    if why is not None and why.startswith(kernel_status.OTHER_HYPOT):
        pytest.skip(why)  # a Python other than 3.11: the Python loops are this one's results
    assert why is None, f"{why} (see: python setup.py build_ext --inplace)"
    assert COMPILED


def test_a_build_without_the_outer_laws_is_not_used(monkeypatch) -> None:
    """A build from before the outer loop's laws were compiled (an install not redone)."""
    old = types.SimpleNamespace(run=lambda *a: None)
    monkeypatch.setattr(kernel_status, "built", lambda: pathlib.Path("_kernel.so"))
    monkeypatch.setattr(kernel_status, "stale_build", lambda: None)
    monkeypatch.setattr(kernel_status.importlib, "import_module", lambda name: old)
    module, why = kernel_status.load()
    assert module is None
    assert why is not None and why.startswith("sitl._kernel lacks") and "make rebuilds" in why
    assert "shape_reference" in why


@needs_kernel
def test_a_kernel_whose_hypot_is_not_this_pythons_is_not_used(monkeypatch) -> None:
    """On a Python that rounds math.hypot otherwise (3.12 changed its algorithm) the
    extension's laws would not be the Python's twin: the vehicle runs the Python."""
    real = kernel_status.load()[0]
    other = types.SimpleNamespace(
        **{name: getattr(real, name) for name in kernel_status.FUNCTIONS},
    )
    other.hypot = lambda a, b: (
        math.nextafter(math.hypot(a, b), math.inf) if a < 1e-300 else math.hypot(a, b)
    )
    monkeypatch.setattr(kernel_status.importlib, "import_module", lambda name: other)
    module, why = kernel_status.load()
    assert module is None
    assert why is not None and why.startswith(kernel_status.OTHER_HYPOT)
    monkeypatch.setattr(kernel_status, "problem", lambda: why)
    assert kernel_status.main() == 0, "no rebuild helps: a note, not an error"
