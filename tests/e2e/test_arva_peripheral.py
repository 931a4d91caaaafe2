"""The ARVA receiver as a MAVLink peripheral, seen by a stock pymavlink client (issue 3).

One transmitter 60 m north of home, 1 m deep, moment pointing north. A client flies the SITL
by setpoints and checks what component 158 publishes as ``DEBUG_FLOAT_ARRAY`` "ARVA": nothing
at 61 m; at 34 m and 5 m a flux axis that, turned into NED with ATTITUDE, lies along the true
dipole field (also after yawing 90°) and a distance near the true range; after marking its
channel with MAV_CMD_USER_1, no signal again.
"""

import math
import pathlib

import numpy as np
import pytest

from tests.e2e.conftest import Launch
from tests.e2e.mavclient import GroundStation, mavlink

POS_YAW = 0b1001_1111_1000  # position + yaw (velocity, acceleration, yaw rate ignored)
TX_NED = np.array([60.0, 0.0, 1.0])
MOMENT_NED = np.array([1.0, 0.0, 0.0])

WORLD = """
home: {lat_deg: 47.4210, lon_deg: 10.9850, alt_m: 2600.0}
area:
  corners_ne_m: [[-20, -40], [-20, 40], [100, 40], [100, -40]]
transmitters:
  explicit:
    - {ne_m: [60, 0], depth_m: 1.0, moment_ned: [1, 0, 0]}
gps: {horizontal_m: 0.05, vertical_m: 0.05, tau_s: 60}
arva: {moment_spread: 0.0}  # the nominal 1 A m^2: the test places the range's edge exactly
"""


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body (FRD) → NED for ZYX Euler angles, written out independently of the product."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
            [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
            [-sp, sr * cp, cr * cp],
        ]
    )


def _true_field(pos_ned: np.ndarray) -> np.ndarray:
    r = TX_NED - pos_ned
    dist = np.linalg.norm(r)
    rhat = r / dist
    return (3.0 * rhat * (rhat @ MOMENT_NED) - MOMENT_NED) / (4.0 * math.pi * dist**3)


def _readings(gs: GroundStation, seconds: float) -> list[tuple[np.ndarray, list[float]]]:
    """ARVA readings during ``seconds`` of sim time, each with the NED position and the
    rotation of the ATTITUDE message nearest its timestamp."""
    out: list[tuple[np.ndarray, list[float]]] = []
    attitudes: list[tuple[float, np.ndarray]] = []

    def collect(g: GroundStation, m: object) -> None:
        t = m.get_type()  # type: ignore[attr-defined]
        if t == "ATTITUDE":
            attitudes.append((m.time_boot_ms / 1e3, _rotation(m.roll, m.pitch, m.yaw)))  # type: ignore[attr-defined]
        elif t == "DEBUG_FLOAT_ARRAY" and m.get_srcComponent() == 158:  # type: ignore[attr-defined]
            out.append((np.array([m.time_usec / 1e6]), list(m.data[:6])))  # type: ignore[attr-defined]

    gs.sim_wait(seconds, collect)
    pos = np.array(gs.local_ned())
    result = []
    for stamp, data in out:
        t = float(stamp[0])
        rot = min(attitudes, key=lambda a: abs(a[0] - t))[1]
        result.append((pos, data + list(rot.ravel())))
    return result


def _axis_error_deg(flux_ned: np.ndarray, field: np.ndarray) -> float:
    c = abs(float(flux_ned @ field)) / (np.linalg.norm(flux_ned) * np.linalg.norm(field))
    return math.degrees(math.acos(min(1.0, float(c))))


def _fly_to(gs: GroundStation, ned: tuple[float, float, float], yaw: float) -> None:
    def send(g: GroundStation, m: object) -> None:
        if m.get_type() == "LOCAL_POSITION_NED":  # type: ignore[attr-defined]
            g.position_target(POS_YAW, pos=ned, yaw=yaw)

    gs.position_target(POS_YAW, pos=ned, yaw=yaw)
    gs.until(
        lambda g: (
            math.dist(g.local_ned(), ned) < 0.3
            and g.speed() < 0.1
            and abs(math.remainder(g.latest["ATTITUDE"].yaw - yaw, 2 * math.pi)) < 0.03
        ),
        60.0,
        send,
    )


def _check(gs: GroundStation, true_range: float) -> None:
    readings = _readings(gs, 6.0)
    with_signal = [(p, d) for p, d in readings if d[0] >= 0]
    assert len(with_signal) >= 3, f"only {len(with_signal)} readings with signal in 6 s"
    for pos, d in with_signal:
        rot = np.array(d[6:15]).reshape(3, 3)
        flux_ned = rot @ np.array(d[1:4])
        field = _true_field(pos)
        assert _axis_error_deg(flux_ned, field) < 25.0
        assert abs(d[0] - true_range) / true_range < 0.35
        assert d[4] == 1 and d[5] == 1


@pytest.fixture
def world(tmp_path: pathlib.Path) -> pathlib.Path:
    path = tmp_path / "one_transmitter.yaml"
    path.write_text(WORLD)
    return path


def test_arva_readings_follow_the_dipole_and_marking_silences_it(
    launch: Launch, world: pathlib.Path
) -> None:
    gs = launch(speedup=10.0, world=world).gs
    gs.set_interval(mavlink.MAVLINK_MSG_ID_ATTITUDE, 50)
    gs.set_interval(mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10)
    gs.take_off(10.0)
    _fly_to(gs, (0.0, 0.0, -10.0), 0.0)

    # 61 m from the transmitter (60 m north, 11 m below): out of range.
    assert math.dist(gs.local_ned(), TX_NED) == pytest.approx(61.0, abs=0.3)
    far = _readings(gs, 4.0)
    assert far, "the peripheral publishes no-signal readings too"
    assert all(d[0] == -1 and d[5] == -1 for _, d in far)

    n34 = 60.0 - math.sqrt(34.0**2 - 11.0**2)
    for yaw in (0.0, math.pi / 2):
        _fly_to(gs, (n34, 0.0, -10.0), yaw)
        _check(gs, math.dist(gs.local_ned(), TX_NED))
    for yaw in (0.0, math.pi / 2):
        _fly_to(gs, (60.0, 0.0, -4.0), yaw)
        _check(gs, math.dist(gs.local_ned(), TX_NED))

    assert gs.command(mavlink.MAV_CMD_USER_1, 1, component=158) == mavlink.MAV_RESULT_ACCEPTED
    gs.sim_wait(1.0)
    after = _readings(gs, 4.0)
    assert after and all(d[0] == -1 and d[5] == -1 for _, d in after)


def test_marking_an_unknown_channel_is_refused_with_a_reason(
    launch: Launch, world: pathlib.Path
) -> None:
    gs = launch(speedup=10.0, world=world).gs
    before = len(gs.statustexts)
    assert gs.command(mavlink.MAV_CMD_USER_1, 7, component=158) == mavlink.MAV_RESULT_DENIED
    text = gs.wait_statustext("ARVA", since=before)
    assert "channel 7" in text
