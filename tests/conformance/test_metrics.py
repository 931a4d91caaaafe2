"""The conformance metrics against analytic step responses, and the acceptance rule."""

import math

import numpy as np
import pytest

from tests.conformance import metrics


def test_first_order_step_rise_and_settling_are_tau_ln9_and_tau_ln20() -> None:
    tau, t0 = 0.8, 2.0
    t = np.arange(0.0, 12.0, 0.001)
    y = np.where(t < t0, 0.0, 3.0 * (1.0 - np.exp(-(t - t0) / tau)))
    r = metrics.step_response(t, y, t0, 0.0, 3.0)
    assert r.delay_s == pytest.approx(tau * math.log(1 / 0.9), abs=2e-3)
    assert r.rise_s == pytest.approx(tau * math.log(9.0), abs=2e-3)
    assert r.settling_s == pytest.approx(tau * math.log(20.0), abs=2e-3)
    assert r.overshoot == 0.0
    assert r.final == pytest.approx(3.0, abs=1e-3)


def test_second_order_overshoot_is_exp_of_minus_pi_zeta_over_sqrt_one_minus_zeta2() -> None:
    zeta, wn = 0.4, 2.0
    wd = wn * math.sqrt(1 - zeta * zeta)
    phi = math.acos(zeta)
    t = np.arange(0.0, 20.0, 0.001)
    y = 1.0 - np.exp(-zeta * wn * t) * np.sin(wd * t + phi) / math.sqrt(1 - zeta * zeta)
    step = -5.0  # a descending step: y from 0 to -5
    r = metrics.step_response(t, step * y, 0.0, 0.0, step)
    expected = math.exp(-math.pi * zeta / math.sqrt(1 - zeta * zeta))
    assert r.overshoot_pct == pytest.approx(100.0 * expected, abs=0.05)
    assert r.overshoot == pytest.approx(abs(step) * expected, abs=5e-3)
    assert r.peak == pytest.approx(step * (1 + expected), abs=5e-3)


def test_a_signal_outside_the_band_at_the_end_has_not_settled() -> None:
    t = np.linspace(0.0, 5.0, 501)
    r = metrics.step_response(t, 0.5 * t, 0.0, 0.0, 10.0)
    assert r.settling_s is None
    assert r.rise_s is None  # it never reaches 90 %


@pytest.mark.parametrize(
    ("reference", "value", "unit", "ok"),
    [
        (10.0, 11.4, "s", True),  # within 15 % of 10 s
        (10.0, 11.6, "s", False),
        (1.0, 1.29, "s", True),  # the 0.3 s floor is larger than 15 %
        (1.0, 1.31, "s", False),
        (0.0, 0.29, "m", True),
        (2.0, -0.31, "m/s", False),
        (None, None, "s", True),  # neither settled
        (None, 1.0, "s", False),
    ],
)
def test_within_is_15_percent_or_the_floor_whichever_is_larger(
    reference: float | None, value: float | None, unit: str, ok: bool
) -> None:
    assert metrics.within(reference, value, unit) is ok


def test_compare_takes_the_mean_of_arducopters_runs() -> None:
    def run(v: float | None) -> list[metrics.Metric]:
        return [metrics.Metric("takeoff", "settling time (5 %)", v, "s", True)]

    rows = metrics.compare([run(9.0), run(10.0)], run(6.0))
    assert rows[0].reference == pytest.approx(9.5)
    assert rows[0].runs_agree and not rows[0].ok
    assert "**no**" in metrics.markdown_table(rows)


def test_a_log_gives_the_motion_of_the_source_asked_for() -> None:
    # The EKF (LOCAL_POSITION_NED) lagging what the simulator (SIM2) says the vehicle did.
    def motion(kind: str, vx: float) -> list[dict[str, object]]:
        return [
            {"mavpackettype": kind, "time_boot_ms": ms, "_t": ms / 1e3, "x": 0.0, "y": 0.0,
             "z": -10.0, "vx": vx, "vy": 0.0, "vz": 0.0}
            for ms in range(0, 1000, 20)
        ]  # fmt: skip

    records = motion(metrics.TELEMETRY, 1.9) + motion(metrics.TRUTH, 2.0)
    believed = metrics.FlightLog(records)
    flown = metrics.FlightLog(records, metrics.TRUTH)
    assert len(believed.t) == len(flown.t) == 50
    assert set(believed.vx) == {1.9}
    assert set(flown.vx) == {2.0}
